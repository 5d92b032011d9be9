"""Per-keyframe affine exposure: rendered colour c -> A c + b with A (3x3), b (3,).

Real cameras change gain and white balance between frames; letting each keyframe own an affine
correction keeps those changes out of the Gaussian colours. The first keyframe stays at identity
(it fixes the colour gauge, otherwise colours and all exposures could drift together).
"""
from __future__ import annotations

import torch


class Exposures:
    def __init__(self):
        self.params: dict[int, torch.Tensor] = {}   # kf_id -> (3, 4) = [A | b]

    def add(self, kf_id: int, trainable: bool, value: torch.Tensor | None = None) -> torch.Tensor:
        """Create the correction of `kf_id`, `value` (3, 4) or the identity, and return its parameter tensor."""
        if kf_id in self.params:
            raise ValueError(f"exposure for keyframe {kf_id} already exists")
        start = torch.cat([torch.eye(3), torch.zeros(3, 1)], dim=1) if value is None else value
        param = start.detach().to(torch.float32).clone().requires_grad_(trainable)
        self.params[kf_id] = param
        return param

    def apply(self, kf_id: int | None, image: torch.Tensor) -> torch.Tensor:
        """Corrected image (3, H, W); `kf_id=None` (a novel view) leaves it unchanged."""
        if kf_id is None:
            return image
        if kf_id not in self.params:
            raise KeyError(f"no exposure for keyframe {kf_id}")
        matrix = self.params[kf_id]
        return torch.einsum("ij,jhw->ihw", matrix[:, :3], image) + matrix[:, 3, None, None]
