"""What every monocular prior returns, and the small pieces all backends share."""
from __future__ import annotations

import importlib
from dataclasses import dataclass

import cv2
import numpy as np

VALUE_KINDS = ("depth", "disparity")
MODELS_EXTRA = "pip install fgslam[models]"


class MissingPackageError(ImportError):
    """An optional package a prior backend needs is not installed (message names the extra)."""


def require_package(module: str, kind: str):
    """Import `module` or raise MissingPackageError naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingPackageError(
            f"mono.kind={kind} needs the package '{module}' ({exc}); install it with "
            f"`{MODELS_EXTRA}`") from exc


@dataclass(frozen=True)
class PriorOutput:
    """One frame's prior at the input image's resolution.

    value: (H, W) float32, relative depth or disparity as the backend produced it.
    kind: "depth" or "disparity" - the space the prior is affine-invariant in (scale and shift
        there are unknown unless `metric`).
    metric: True only when the values are metres.
    simulated: True when the prior was made from ground truth (benchmarks only, never a result).
    """

    value: np.ndarray
    kind: str
    metric: bool = False
    simulated: bool = False

    def __post_init__(self):
        if self.kind not in VALUE_KINDS:
            raise ValueError(f"PriorOutput.kind must be one of {VALUE_KINDS}, got {self.kind!r}")
        if self.value.ndim != 2 or self.value.dtype != np.float32:
            raise ValueError(f"PriorOutput.value must be (H, W) float32, got {self.value.shape} "
                             f"{self.value.dtype}")

    def depth(self, max_ratio: float = 1e3) -> np.ndarray:
        """Positive relative depth, the form the tracker and fusion consume.

        Disparity is inverted. Values are first clipped to at least max(value) / max_ratio, so
        zero or negative outputs (ReLU heads, affine shifts) become the farthest plausible depth
        instead of inf or a sign flip.
        """
        top = float(np.nanmax(self.value))
        if not np.isfinite(top) or top <= 0:
            raise ValueError(f"prior has no positive {self.kind} value (max {top}); cannot form depth")
        clipped = np.clip(np.nan_to_num(self.value, nan=top / max_ratio), top / max_ratio, None)
        return (1.0 / clipped if self.kind == "disparity" else clipped).astype(np.float32)


class MonoPrior:
    """Base of the backends: `prior(image, frame=None) -> PriorOutput`.

    Subclasses set `kind`, `metric`, `simulated` (what their outputs declare) and implement
    `predict(image, frame) -> (H, W) array` at any resolution; the base checks the image and
    resizes the prediction back to the input resolution.
    """

    kind: str = "depth"
    metric: bool = False
    simulated: bool = False
    name: str = "prior"

    def predict(self, image: np.ndarray, frame) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, image: np.ndarray, frame=None) -> PriorOutput:
        image = check_image(image)
        value = self.predict(image, frame)
        return PriorOutput(resize_map(value, image.shape[:2]), self.kind, self.metric, self.simulated)

    def describe(self) -> dict:
        """What identifies this prior's outputs (stored beside a cache, reported in metrics)."""
        return {"name": self.name, "kind": self.kind, "metric": self.metric,
                "simulated": self.simulated}


def check_image(image: np.ndarray) -> np.ndarray:
    """Images enter as HxWx3 float32 RGB in [0, 1] (DESIGN convention)."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"mono prior expects an HxWx3 RGB image, got shape {image.shape}")
    if image.dtype != np.float32:
        raise ValueError(f"mono prior expects float32 RGB in [0, 1], got {image.dtype}")
    return image


def resize_map(value: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a single-channel map to (H, W), float32."""
    value = np.asarray(value, dtype=np.float32)
    if value.shape == tuple(hw):
        return np.ascontiguousarray(value)
    return cv2.resize(value, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)


def resize_image(image: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Area filter when shrinking (no aliasing), bilinear when enlarging."""
    if image.shape[:2] == tuple(hw):
        return image
    shrink = hw[0] * hw[1] < image.shape[0] * image.shape[1]
    return cv2.resize(image, (hw[1], hw[0]),
                      interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
