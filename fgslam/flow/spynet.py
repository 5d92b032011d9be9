"""SPyNet (Ranjan & Black, CVPR 2017) in torch, with the original Torch7 weights.

The original (``anuragranj/spynet``, Lua) does, and this module reproduces:
- images RGB in [0, 1], each channel normalised with the ImageNet mean (0.485, 0.456, 0.406) and
  std (0.229, 0.224, 0.225); resized (bilinear) so both sides are multiples of 32;
- a pyramid by 2x2 average pooling, as many levels as the image supports: 1 for a longest side
  <= 32, 2 for <= 64, ... 5 for <= 512, 6 above; level 1 is the coarsest and runs ``modelL1``;
- level k input: [img1, img2 warped by the current flow, current flow] (8 channels), output a
  flow residual added to the current flow; flows are in pixels of their level (x then y), doubled
  when upsampled 2x to the next level; warping samples bilinearly, clamping at the border.
- the final flow is resized back to the input size with x/y rescaled.

An initial flow enters where SPyNet's own coarse-to-fine flow does: area-downsampled to the
coarsest level (in that level's pixels), level 1 warps img2 by it and adds its residual (with the
zero flow input that level was trained on; feeding it the initial flow instead left a 6 px error
uncorrected on synthetic pairs), and every finer level warps by the current flow as usual. This is
"warp by the initial flow, estimate the residual, compose" done at every level. On the shared TUM
frames at 320x240 with an 8 px smooth init error it beat warping the full image once and running
the pyramid on the residual (median EPE 1.2 vs 2.1 px at a gap of 1 frame; mean 1.5 vs 2.2 px at 3,
4.0 vs 4.4 px at 6): a single image warp blurs the input and the network never sees the init.

``levels`` stops the pyramid early, at a coarser level than the image supports: the flow of level
``levels`` (1/2^(n - levels) of the image) is upsampled to full size. Each level is five 7x7
convolutions at its resolution, so the finest levels dominate the cost (DESIGN: ~1.15 s for one
level at 512x384 on 2 cores, ~60 ms at 128x96).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fgslam.errors import ConfigError, MissingFileError
from fgslam.flow.base import FlowEstimator
from fgslam.runtime.weights import find_weights

MAX_LEVELS = 6
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def pyramid_depth(height: int, width: int) -> int:
    """Levels the original runs for an image whose longest side (rounded up to 32) is this long."""
    longest = max(height, width)
    for levels in range(1, MAX_LEVELS):
        if longest <= 16 * 2 ** levels:
            return levels
    return MAX_LEVELS


def level_network() -> nn.Sequential:
    """One pyramid level: five 7x7 convolutions 8 -> 32 -> 64 -> 32 -> 16 -> 2 with ReLUs between."""
    widths = (8, 32, 64, 32, 16, 2)
    layers: list[nn.Module] = []
    for i, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Conv2d(c_in, c_out, kernel_size=7, padding=3))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def load_torch7_level(path: Path) -> nn.Sequential:
    """A level network with the weights of one original ``modelL{k}_F.t7`` file."""
    import torchfile

    model = torchfile.load(str(path))
    convs = [m for m in model._obj[b"modules"] if m.torch_typename().endswith(b"SpatialConvolution")]
    net = level_network()
    targets = [m for m in net if isinstance(m, nn.Conv2d)]
    if len(convs) != len(targets):
        raise ConfigError(f"{path} (tracking.weights): expected {len(targets)} convolutions in the SPyNet level, "
                          f"found {len(convs)}")
    for conv, target in zip(convs, targets):
        weight = torch.from_numpy(np.asarray(conv._obj[b"weight"], dtype=np.float32))
        bias = torch.from_numpy(np.asarray(conv._obj[b"bias"], dtype=np.float32))
        if weight.shape != target.weight.shape or bias.shape != target.bias.shape:
            raise ConfigError(f"{path} (tracking.weights): convolution weight {tuple(weight.shape)} does not match "
                              f"the SPyNet layout {tuple(target.weight.shape)}")
        target.weight.data.copy_(weight)
        target.bias.data.copy_(bias)
    return net.eval()


def warp_torch(image: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """``image`` (B, C, H, W) sampled at p + flow(p) (flow (B, 2, H, W) in pixels), border-clamped."""
    _, _, h, w = image.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=flow.dtype, device=flow.device),
                            torch.arange(w, dtype=flow.dtype, device=flow.device), indexing="ij")
    gx = (xs + flow[:, 0]) * (2.0 / max(w - 1, 1)) - 1.0
    gy = (ys + flow[:, 1]) * (2.0 / max(h - 1, 1)) - 1.0
    return F.grid_sample(image, torch.stack([gx, gy], dim=-1), mode="bilinear",
                         padding_mode="border", align_corners=True)


class SpyNet(nn.Module):
    """The pyramid: ``forward(img1, img2, init)`` on normalised (B, 3, H, W) images with H, W multiples
    of 2^(depth-1) returns the flow of level ``len(self.levels)`` in that level's pixels; ``init``
    (B, 2, h, w) in pixels of an h x w image, or None, is the starting flow of level 1."""

    def __init__(self, levels: list[nn.Sequential], depth: int):
        super().__init__()
        self.levels = nn.ModuleList(levels)
        self.depth = depth

    def forward(self, img1: torch.Tensor, img2: torch.Tensor, init: torch.Tensor | None = None) -> torch.Tensor:
        pyramid = [(img1, img2)]
        for _ in range(self.depth - 1):
            a, b = pyramid[-1]
            pyramid.append((F.avg_pool2d(a, 2), F.avg_pool2d(b, 2)))
        pyramid.reverse()
        a, _ = pyramid[0]
        if init is None:
            flow = a.new_zeros(a.shape[0], 2, a.shape[2], a.shape[3])
        else:
            scale = torch.tensor([a.shape[3] / init.shape[3], a.shape[2] / init.shape[2]], dtype=a.dtype,
                                 device=a.device).view(1, 2, 1, 1)
            flow = F.interpolate(init, size=a.shape[2:], mode="area") * scale
        for k, net in enumerate(self.levels):
            a, b = pyramid[k]
            if k > 0:
                flow = 2.0 * F.interpolate(flow, size=a.shape[2:], mode="bilinear", align_corners=False)
            # Level 1 was trained with a zero flow input: an initial flow only warps its image.
            flow_input = torch.zeros_like(flow) if k == 0 else flow
            flow = flow + net(torch.cat([a, warp_torch(b, flow), flow_input], dim=1))
        return flow


class SpyNetFlow(FlowEstimator):
    """SPyNet from the original Torch7 files ``modelL{1..6}_F.t7`` in ``weights`` (a folder).

    ``levels``: how many pyramid levels to run, coarsest first (None: all the image supports).
    """

    name = "spynet"

    def __init__(self, weights: str | Path | None = None, device: str = "cpu",
                 levels: int | None = None, fb_check: bool = True):
        super().__init__(fb_check)
        if levels is not None and not 1 <= int(levels) <= MAX_LEVELS:
            raise ConfigError(f"spynet flow: levels (tracking.flow_levels) must be 1..{MAX_LEVELS} "
                              f"or null, got {levels}")
        self.levels = None if levels is None else int(levels)
        self.device = torch.device(device)
        folder = find_weights("spynet", weights)
        self._level_nets = []
        for k in range(1, (self.levels or MAX_LEVELS) + 1):
            path = folder / f"modelL{k}_F.t7"
            if not path.is_file():
                raise MissingFileError(
                    f"spynet flow: weights file not found: {path} (set tracking.weights to the folder "
                    f"holding modelL1_F.t7 .. modelL{MAX_LEVELS}_F.t7)")
            self._level_nets.append(load_torch7_level(path).to(self.device))

    @torch.inference_mode()
    def _estimate(self, img1: np.ndarray, img2: np.ndarray, init_flow: np.ndarray | None) -> np.ndarray:
        h, w = img1.shape[:2]
        h32, w32 = 32 * -(-h // 32), 32 * -(-w // 32)
        depth = pyramid_depth(h32, w32)
        run = depth if self.levels is None else min(self.levels, depth)
        mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=self.device).view(1, 3, 1, 1)

        def prepare(image: np.ndarray) -> torch.Tensor:
            x = torch.from_numpy(image).to(self.device).permute(2, 0, 1)[None]
            x = F.interpolate(x, size=(h32, w32), mode="bilinear", align_corners=False)
            return (x - mean) / std

        net = SpyNet(self._level_nets[:run], depth)
        init = None if init_flow is None else torch.from_numpy(init_flow).to(self.device).permute(2, 0, 1)[None]
        flow = net(prepare(img1), prepare(img2), init)
        fh, fw = flow.shape[2:]
        flow = F.interpolate(flow, size=(h, w), mode="bilinear", align_corners=False)
        flow = flow * torch.tensor([w / fw, h / fh], device=self.device).view(1, 2, 1, 1)
        return flow[0].permute(1, 2, 0).cpu().numpy().astype(np.float32)
