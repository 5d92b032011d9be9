"""torchvision's RAFT (Teed & Deng, ECCV 2020), small or large.

Weights: a ``.pth`` state dict given as ``weights``, else torchvision's default weights for the
model through its own loader from the torch hub cache (``$TORCH_HOME/hub/checkpoints``), downloaded
there only with ``allow_download`` (config ``tracking.allow_download``). Preprocessing is torchvision's
``OpticalFlow`` preset: RGB scaled to [-1, 1]; images are padded (edge replicate) to multiples of 8,
RAFT's feature stride.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from fgslam.errors import ConfigError, MissingFileError
from fgslam.flow.base import ResidualNetworkFlow
from fgslam.flow.torchvision_raft import raft_module

MODELS = ("small", "large")
MIN_SIZE = 128


def build_raft(model: str, weights: str | Path | None, allow_download: bool = False) -> torch.nn.Module:
    """RAFT ``model`` with weights from the given ``.pth`` or from torchvision's default weights."""
    if model not in MODELS:
        raise ConfigError(f"raft flow: unknown model {model!r} (tracking.flow_model); expected one of {MODELS}")
    raft = raft_module()
    net = raft.raft_small(weights=None) if model == "small" else raft.raft_large(weights=None)
    if weights is not None:
        path = Path(weights)
        if not path.is_file():
            raise MissingFileError(f"raft flow: weights file not found: {path} (tracking.weights: "
                                   f"a RAFT-{model} state dict .pth, or null for torchvision's cache)")
        state = torch.load(path, map_location="cpu", weights_only=True)
    else:
        default = (raft.Raft_Small_Weights if model == "small" else raft.Raft_Large_Weights).DEFAULT
        cached = Path(torch.hub.get_dir()) / "checkpoints" / Path(default.url).name
        if not (cached.is_file() or allow_download):
            raise MissingFileError(
                f"raft flow: RAFT-{model} weights are not in torchvision's cache ({cached}); set tracking.weights "
                "to a .pth state dict, or tracking.allow_download=true to fetch them")
        try:
            state = default.get_state_dict(progress=False)
        except OSError as err:
            raise MissingFileError(
                f"raft flow: RAFT-{model} weights are not in torchvision's cache ({cached}) and could "
                f"not be downloaded ({err}); set tracking.weights to a .pth state dict") from None
    try:
        net.load_state_dict(state)
    except RuntimeError as err:
        raise ConfigError(f"raft flow: tracking.weights do not fit RAFT-{model}: {err}") from None
    return net.eval()


class RaftFlow(ResidualNetworkFlow):
    """RAFT with ``iters`` recurrent updates; the last update's flow is returned."""

    name = "raft"

    def __init__(self, weights: str | Path | None = None, device: str = "cpu", model: str = "small",
                 iters: int = 12, fb_check: bool = True, allow_download: bool = False):
        super().__init__(fb_check)
        if int(iters) < 1:
            raise ConfigError(f"raft flow: iters (tracking.flow_iters) must be >= 1, got {iters}")
        self.iters = int(iters)
        self.device = torch.device(device)
        self.net = build_raft(model, weights, allow_download).to(self.device)

    @torch.inference_mode()
    def _infer(self, img1: np.ndarray, img2: np.ndarray) -> np.ndarray:
        h, w = img1.shape[:2]
        if min(h, w) < MIN_SIZE:
            raise ConfigError(f"raft flow: images must be at least {MIN_SIZE}x{MIN_SIZE}, got {w}x{h} "
                              "(data.size, data.pixels)")
        pad = (0, -w % 8, 0, -h % 8)

        def prepare(image: np.ndarray) -> torch.Tensor:
            x = torch.from_numpy(image).to(self.device).permute(2, 0, 1)[None] * 2.0 - 1.0
            return F.pad(x, pad, mode="replicate")

        flow = self.net(prepare(img1), prepare(img2), num_flow_updates=self.iters)[-1]
        return flow[0, :, :h, :w].permute(1, 2, 0).cpu().numpy().astype(np.float32)
