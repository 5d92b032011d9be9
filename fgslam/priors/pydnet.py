"""PyDNet++ (mobilePydnet, Aleotti et al.) run through TFLite.

Input `im0`: 1x448x640x3 RGB in [0, 1]. The graph has three outputs, all bilinearly resized to
448x640 inside the network from the decoder's half, quarter and eighth resolution levels
(`PSD/resize_images`, `_1`, `_2`, per the authors' Android app). We use `PSD/resize_images`,
the half-resolution level: it is the finest (it keeps the most high-frequency detail of the
three on TUM frames).

Sign and scale, measured on the 200 shared TUM fr1/rpy frames (640x480, undistorted):
the raw output is DEPTH-LIKE - it rises with depth (per-frame Spearman with GT depth: mean 0.30,
median 0.39, positive on 76% of frames; the README's single-frame 0.64 is on the good side) - and
has no metric scale (roughly -20..260, frame dependent, occasionally slightly negative). Which
affine model fits it, abs-rel after a per-frame least-squares fit (best constant: 0.237):
  raw affine in depth                          0.225
  raw affine in inverse depth (negative scale) 0.201
  1/raw affine in inverse depth                0.196   <- used
So the backend declares kind="disparity" with value = 1/raw (raw clipped to at least 1e-3 of
its maximum first): the standard affine-invariant-disparity convention, the one DSPO's
theta / D_mono + gamma assumes. depth() then gives back the clipped raw output.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.errors import ConfigError, MissingFileError
from fgslam.runtime.weights import find_weights

from .base import MonoPrior, require_package, resize_image

INPUT_HW = (448, 640)
OUTPUT_NAME = "PSD/resize_images/ResizeBilinear"


class PydnetPrior(MonoPrior):
    kind = "disparity"
    metric = False
    name = "pydnet"

    def __init__(self, weights: str | Path | None = None, num_threads: int | None = None):
        path = find_weights("pydnet", weights or None)
        if not path.is_file():
            raise MissingFileError(
                f"PyDNet++ weights not found at {path}; set mono.weights to the "
                f"optimized_pydnet++.tflite file")
        litert = require_package("ai_edge_litert.interpreter", "pydnet")
        try:
            self._interp = litert.Interpreter(model_path=str(path), num_threads=num_threads)
        except (ValueError, RuntimeError) as exc:
            raise ConfigError(f"mono.weights={path} is not a TFLite model ({exc})") from None
        self._interp.allocate_tensors()
        inputs = self._interp.get_input_details()
        outputs = {d["name"]: d["index"] for d in self._interp.get_output_details()}
        if (len(inputs) != 1 or tuple(inputs[0]["shape"]) != (1, *INPUT_HW, 3)
                or OUTPUT_NAME not in outputs):
            raise ConfigError(
                f"mono.weights={path} is not the PyDNet++ model: expected one input 1x448x640x3 and "
                f"an output '{OUTPUT_NAME}', got inputs {[tuple(d['shape']) for d in inputs]} and "
                f"outputs {sorted(outputs)}")
        self._input = inputs[0]["index"]
        self._output = outputs[OUTPUT_NAME]
        self.weights = path

    def predict(self, image: np.ndarray, frame) -> np.ndarray:
        x = np.ascontiguousarray(resize_image(image, INPUT_HW), dtype=np.float32)[None]
        self._interp.set_tensor(self._input, x)
        self._interp.invoke()
        raw = self._interp.get_tensor(self._output)[0, :, :, 0]
        return 1.0 / np.clip(raw, 1e-3 * max(float(raw.max()), 1e-6), None)

    def describe(self) -> dict:
        return {**super().describe(), "weights": str(self.weights)}
