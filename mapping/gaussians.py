"""The Gaussian map: per-Gaussian parameters in their optimisation space, plus an anchor keyframe.

Parameters live in unconstrained form (log-scales, opacity logits, unnormalised quaternions wxyz,
SH coefficients) so Adam can move them freely; `activated()` maps them to what the rasterizer takes.
Each Gaussian remembers the keyframe that created it (`anchor`), which deformation uses to move it
with that keyframe's pose and depth updates.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from mapping.sh import num_coefficients, sh_to_rgb

PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest")


@dataclass
class Activated:
    """Rasterizer-ready values for the current parameters."""
    means: torch.Tensor       # (N, 3)
    quats: torch.Tensor       # (N, 4) unit, wxyz
    scales: torch.Tensor      # (N, 3) > 0
    opacities: torch.Tensor   # (N,)


class GaussianModel:
    """Parameter tensors (leaf, float32) keyed by PARAM_NAMES, and an int64 `anchor` per Gaussian."""

    def __init__(self, sh_degree: int = 0):
        self.sh_degree = sh_degree
        rest = num_coefficients(sh_degree) - 1
        shapes = {"means": (0, 3), "log_scales": (0, 3), "quats": (0, 4), "opacity_logits": (0,),
                  "sh_dc": (0, 3), "sh_rest": (0, rest, 3)}
        self.params = {name: torch.zeros(shapes[name]).requires_grad_() for name in PARAM_NAMES}
        self.anchor = torch.zeros(0, dtype=torch.int64)

    def __len__(self) -> int:
        return self.params["means"].shape[0]

    def _rows(self, rows: torch.Tensor | None) -> dict[str, torch.Tensor]:
        return self.params if rows is None else {name: value[rows] for name, value in self.params.items()}

    def new_tensors(self, means, log_scales, quats, opacity_logits, sh_dc, sh_rest=None) -> dict:
        """Check shapes of candidate Gaussians and return them as a detached float32 dict."""
        n = means.shape[0]
        rest = num_coefficients(self.sh_degree) - 1
        if sh_rest is None:
            sh_rest = torch.zeros(n, rest, 3)
        values = {"means": means, "log_scales": log_scales, "quats": quats,
                  "opacity_logits": opacity_logits, "sh_dc": sh_dc, "sh_rest": sh_rest}
        expected = {"means": (n, 3), "log_scales": (n, 3), "quats": (n, 4),
                    "opacity_logits": (n,), "sh_dc": (n, 3), "sh_rest": (n, rest, 3)}
        for name, shape in expected.items():
            if tuple(values[name].shape) != shape:
                raise ValueError(f"Gaussians: {name} has shape {tuple(values[name].shape)}, "
                                 f"expected {shape}")
        return {k: v.detach().to(torch.float32) for k, v in values.items()}

    def replace(self, params: dict, anchor: torch.Tensor) -> None:
        """Install new parameter tensors (as fresh leaves) and anchors."""
        self.params = {name: params[name].detach().clone().requires_grad_() for name in PARAM_NAMES}
        self.anchor = anchor.to(torch.int64).clone()

    def activated(self, rows: torch.Tensor | None = None) -> Activated:
        """What the rasterizer takes, of every Gaussian or only of `rows` (differentiable either way)."""
        p = self._rows(rows)
        quats = p["quats"]
        return Activated(means=p["means"],
                         quats=quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12),
                         scales=torch.exp(p["log_scales"]),
                         opacities=torch.sigmoid(p["opacity_logits"]))

    def colors(self, camera_centre: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """RGB (N, 3) (or of `rows`) seen from `camera_centre` (3,) in world coordinates."""
        p = self._rows(rows)
        coefficients = torch.cat([p["sh_dc"].unsqueeze(1), p["sh_rest"]], dim=1)
        if self.sh_degree == 0:
            return sh_to_rgb(coefficients, torch.zeros_like(p["means"]))
        directions = p["means"] - camera_centre
        directions = directions / directions.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return sh_to_rgb(coefficients, directions)
