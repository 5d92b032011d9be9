"""Optical flow backends behind one interface.

Contract::

    from fgslam.flow import make_flow, FlowResult
    est = make_flow(name, weights=None, device="cpu", **options)    # name: "dis" | "spynet" | "raft"
    res = est(img1, img2, init_flow=None)                           # -> FlowResult

- ``img1``, ``img2``: HxWx3 float32 RGB in [0, 1], same size.
- ``init_flow``: HxWx2 float32 or None, e.g. the flow predicted by the current poses and depths.
  Every backend refines it: DIS seeds its coarse-to-fine search with it; SPyNet starts its pyramid
  from it (each level warps img2 by the current flow and adds a residual); RAFT, whose torchvision
  forward takes no initial flow, runs on img2 warped by it and composes ``p + r(p) + init(p + r(p))``.
  Long and loop edges need this: DIS and SPyNet alone fail beyond ~50 px of motion.
- ``res.flow`` (H, W, 2) float32, (x, y) in pixels: pixel p of img1 corresponds to p + flow(p) in img2.
- ``res.confidence`` (H, W) float32 in [0, 1]: forward-backward consistency times photometric
  agreement, zero where the flow leaves img2 (formula in ``fgslam.flow.confidence``). With
  ``fb_check=False`` the backward pass is skipped and only the photometric term is used.

Backends and their options (config ``tracking.flow`` picks the backend, ``tracking.weights`` the
weights, ``tracking.flow_*`` the options; ``make_flow_from_config`` maps them):

- ``dis``: OpenCV DIS, no weights. ``preset`` ultrafast | fast | medium | fine (default fine: ``fgslam.flow.dis``).
- ``spynet``: SPyNet with the original Torch7 files ``modelL{1..6}_F.t7``; ``weights`` is their
  folder (default: fgslam/runtime/weights.py finds it). ``levels`` 1..6 stops the pyramid early for speed
  (default None: every level the image size supports).
- ``raft``: torchvision's RAFT. ``model`` small | large, ``iters`` recurrent updates (default 12);
  ``weights`` a ``.pth`` state dict, default torchvision's weights from the torch hub cache (fetched
  only with ``allow_download``).

All backends take ``fb_check`` (default True). The networks run on ``device``; DIS always on CPU.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING

from fgslam.errors import ConfigError
from fgslam.flow.base import FlowEstimator, FlowResult
from fgslam.flow.dis import DISFlow
from fgslam.flow.raft import RaftFlow
from fgslam.flow.spynet import SpyNetFlow

if TYPE_CHECKING:
    from fgslam.tracking.settings import TrackerSettings

BACKENDS: dict[str, type[FlowEstimator]] = {"dis": DISFlow, "spynet": SpyNetFlow, "raft": RaftFlow}

CONFIG_OPTIONS = {
    "dis": {"flow_preset": "preset"},
    "spynet": {"flow_levels": "levels"},
    "raft": {"flow_model": "model", "flow_iters": "iters", "allow_download": "allow_download"},
}
"""``tracking.flow_*`` config keys -> backend options (``flow_fb_check`` applies to all)."""

__all__ = ["BACKENDS", "FlowEstimator", "FlowResult", "make_flow", "make_flow_from_config"]


def make_flow(name: str, weights: str | None = None, device: str = "cpu", **options) -> FlowEstimator:
    """The flow estimator ``name`` with its weights, device and backend options (module docstring)."""
    if name not in BACKENDS:
        raise ConfigError(f"unknown flow backend {name!r} (tracking.flow); expected one of {sorted(BACKENDS)}")
    cls = BACKENDS[name]
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self"}
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise ConfigError(f"flow backend {name!r} got unknown option(s) {unknown}; "
                          f"it accepts {sorted(accepted - {'weights', 'device'})}")
    if "weights" in accepted:
        options["weights"] = weights
    elif weights is not None:
        raise ConfigError(f"flow backend {name!r} takes no weights (tracking.weights={weights!r})")
    if "device" in accepted:
        options["device"] = device
    return cls(**options)


def make_flow_from_config(tracking: TrackerSettings, device: str = "cpu") -> FlowEstimator:
    """The estimator the ``tracking`` settings ask for (``flow``, ``weights``, ``flow_*``)."""
    options = {option: getattr(tracking, key) for key, option in CONFIG_OPTIONS.get(tracking.flow, {}).items()}
    options["fb_check"] = tracking.flow_fb_check
    return make_flow(tracking.flow, tracking.weights, device, **options)
