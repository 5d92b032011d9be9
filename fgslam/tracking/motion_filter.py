"""Motion filter: measure grid flow from the last keyframe to a frame and decide if it is a keyframe."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgslam.geometry import pixel_grid
from fgslam.graph.grid import pool_flow


@dataclass
class FlowMeasurement:
    targets: np.ndarray      # (h, w, 2) where the keyframe's grid pixels land in the frame
    weight: np.ndarray       # (h, w) pooled confidence
    mean_flow: float         # confidence-weighted mean grid flow (grid pixels)
    confidence: float        # mean pooled confidence


def measure_motion(targets: np.ndarray, weight: np.ndarray) -> tuple[float, float]:
    """(confidence-weighted mean flow magnitude, mean confidence) of pooled grid flow."""
    magnitude = np.linalg.norm(targets - pixel_grid(*targets.shape[:2]), axis=-1)
    mass = float(weight.sum())
    mean_flow = float((magnitude * weight).sum() / mass) if mass > 1e-9 else 0.0
    return mean_flow, float(weight.mean())


class MotionFilter:
    """A frame becomes a keyframe when the mean grid flow from the last keyframe exceeds `threshold`.

    Frames whose flow is barely trusted (mean confidence under `min_confidence`: a black or blurred
    frame) never become keyframes: their flow says nothing about the motion, so they get a pose
    from their neighbours instead of anchoring the graph.
    """

    def __init__(self, flow, stride: int, threshold: float, min_confidence: float, border: int = 0):
        self.flow, self.stride, self.border = flow, stride, border
        self.threshold, self.min_confidence = threshold, min_confidence

    def measure(self, keyframe_image: np.ndarray, image: np.ndarray) -> FlowMeasurement:
        result = self.flow(keyframe_image, image)
        targets, weight = pool_flow(result.flow, result.confidence, self.stride, self.border)
        mean_flow, confidence = measure_motion(targets, weight)
        return FlowMeasurement(targets, weight, mean_flow, confidence)

    def is_keyframe(self, m: FlowMeasurement) -> bool:
        return m.confidence >= self.min_confidence and m.mean_flow > self.threshold
