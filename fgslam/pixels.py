"""8-bit pixels and the float images the pipeline computes with (no dependency: data, flow and tracking read it)."""
from __future__ import annotations

import numpy as np


def to_pixels(image: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] -> uint8, rounded: the 8-bit values the loaders divided by 255 (`from_pixels` gives the
    same floats back), within half a grey level for a resampled image (rolling-shutter rectification)."""
    return np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)


def from_pixels(pixels: np.ndarray) -> np.ndarray:
    """uint8 RGB -> float32 RGB in [0, 1], as every loader makes its frames."""
    return pixels.astype(np.float32) / np.float32(255.0)
