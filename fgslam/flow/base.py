"""The flow interface every backend implements: input checks, initial flow, confidence."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from fgslam.flow import warp
from fgslam.flow.confidence import flow_confidence


@dataclass
class FlowResult:
    """``flow`` (H, W, 2) float32: pixel p of img1 matches p + flow in img2; ``confidence`` (H, W) in [0, 1]."""

    flow: np.ndarray
    confidence: np.ndarray


class FlowEstimator(ABC):
    """Callable ``est(img1, img2, init_flow=None) -> FlowResult``.

    Subclasses implement ``_estimate`` (one direction, refining ``init_flow`` when given). With
    ``fb_check`` the backward flow is estimated too (initialised with the inverted initial flow) and
    the confidence combines forward-backward consistency and photometric error
    (``fgslam.flow.confidence``); without it, photometric error only, at half the cost.
    """

    name = "flow"

    def __init__(self, fb_check: bool = True):
        self.fb_check = bool(fb_check)

    def __call__(self, img1: np.ndarray, img2: np.ndarray,
                 init_flow: np.ndarray | None = None) -> FlowResult:
        img1, img2, init_flow = self._check_inputs(img1, img2, init_flow)
        forward = self._estimate(img1, img2, init_flow)
        backward = None
        if self.fb_check:
            init_back = None if init_flow is None else warp.invert(init_flow)
            backward = self._estimate(img2, img1, init_back)
        return FlowResult(forward, flow_confidence(img1, img2, forward, backward))

    def pair(self, img1: np.ndarray, img2: np.ndarray, init_forward: np.ndarray | None = None,
             init_backward: np.ndarray | None = None) -> tuple[FlowResult, FlowResult]:
        """Both directions of a pair, ``(img1 -> img2, img2 -> img1)``, each seeded with its own initial flow.
        With ``fb_check`` each direction is the other's consistency check, so the pair costs two flow
        estimates where two calls cost four: the graph measures most edges in both directions."""
        img1, img2, init_forward = self._check_inputs(img1, img2, init_forward)
        init_backward = self._check_init(init_backward, img2.shape[:2])
        forward = self._estimate(img1, img2, init_forward)
        backward = self._estimate(img2, img1, init_backward)
        check_forward, check_backward = (backward, forward) if self.fb_check else (None, None)
        return (FlowResult(forward, flow_confidence(img1, img2, forward, check_forward)),
                FlowResult(backward, flow_confidence(img2, img1, backward, check_backward)))

    @abstractmethod
    def _estimate(self, img1: np.ndarray, img2: np.ndarray,
                  init_flow: np.ndarray | None) -> np.ndarray:
        """Flow (H, W, 2) float32 from img1 to img2, refining ``init_flow`` when it is given."""

    def _check_inputs(self, img1, img2, init_flow):
        arrays = []
        for label, image in (("img1", img1), ("img2", img2)):
            image = np.asarray(image)
            if image.ndim != 3 or image.shape[2] != 3 or not np.issubdtype(image.dtype, np.floating):
                raise ValueError(f"{self.name} flow: {label} must be an HxWx3 float RGB image in [0, 1], "
                                 f"got shape {image.shape} dtype {image.dtype}")
            arrays.append(np.ascontiguousarray(image, dtype=np.float32))
        if arrays[0].shape != arrays[1].shape:
            raise ValueError(f"{self.name} flow: img1 {arrays[0].shape} and img2 {arrays[1].shape} differ in size")
        return arrays[0], arrays[1], self._check_init(init_flow, arrays[0].shape[:2])

    def _check_init(self, init_flow, shape):
        if init_flow is None:
            return None
        init_flow = np.asarray(init_flow, dtype=np.float32)
        if init_flow.shape != shape + (2,):
            raise ValueError(f"{self.name} flow: init_flow must be {shape + (2,)}, got {init_flow.shape}")
        if not np.all(np.isfinite(init_flow)):
            raise ValueError(f"{self.name} flow: init_flow has non-finite values")
        return init_flow


class ResidualNetworkFlow(FlowEstimator):
    """A network that sees only an image pair: an initial flow is applied by warping img2 with it,
    estimating the residual flow between img1 and the warped img2, and composing the two."""

    def _estimate(self, img1, img2, init_flow):
        if init_flow is None:
            return self._infer(img1, img2)
        residual = self._infer(img1, warp.backward_warp(img2, init_flow))
        return warp.compose(residual, init_flow)

    @abstractmethod
    def _infer(self, img1: np.ndarray, img2: np.ndarray) -> np.ndarray:
        """The network's flow (H, W, 2) float32 from img1 to img2."""
