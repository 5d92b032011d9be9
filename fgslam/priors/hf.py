"""DPT and Depth Anything depth-estimation models through Hugging Face transformers.

`weights` is a local directory holding a transformers checkpoint (config.json, weights and the
image processor's preprocessor_config.json) or a hub id. Hub ids resolve only from the local
cache unless `allow_download=True` (config `mono.allow_download`), so a run never reaches out
silently. Omnidata's DPT-hybrid ships as a timm/PyTorch-Lightning .ckpt: convert it to a
transformers DPT directory first (no converter is included here).

Preprocessing is the checkpoint's own image processor (resize, mean/std normalisation); the
prediction is resized back to the input resolution. Output kind: relative inverse depth
("disparity") for DPT/MiDaS-style and Depth Anything relative checkpoints; checkpoints whose
config says `depth_estimation_type: metric` give metric depth. Omnidata depth checkpoints
predict depth: pass `output="depth"` (config `mono.output`).
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from fgslam.errors import ConfigError, MissingFileError
from fgslam.pixels import to_pixels

from .base import VALUE_KINDS, MonoPrior, require_package

MODEL_TYPES = {"dpt": ("dpt",), "depth_anything": ("depth_anything",)}


def _hide_broken_torchvision() -> None:
    """Make an installed-but-unloadable torchvision look absent to transformers.

    transformers imports torchvision whenever it is installed; a torchvision built for another
    torch (e.g. a CUDA wheel next to CPU torch) then fails with RuntimeError and takes every
    vision model down with it. Marking it absent makes transformers use its PIL processors.
    """
    if "torchvision" in sys.modules:
        return
    try:
        import torchvision  # noqa: F401
    except ImportError:
        return
    except Exception as exc:  # a binary/version mismatch, not a missing package
        for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
            del sys.modules[name]
        sys.modules["torchvision"] = None
        warnings.warn(f"torchvision is installed but cannot be loaded ({exc}); "
                      "transformers will run without it", RuntimeWarning, stacklevel=3)


class TransformersDepthPrior(MonoPrior):
    """`kind` is "dpt" or "depth_anything"; the checkpoint's model_type must match it."""

    def __init__(self, model_kind: str, weights: str | Path | None, device: str = "cpu",
                 allow_download: bool = False, output: str | None = None):
        if model_kind not in MODEL_TYPES:
            raise ConfigError(f"mono.kind={model_kind!r}: not a transformers depth model; "
                              f"expected one of {sorted(MODEL_TYPES)}")
        if not weights:
            raise ConfigError(f"mono.kind={model_kind} needs mono.weights: a local checkpoint "
                              "directory or a hub id")
        if output is not None and output not in VALUE_KINDS:
            raise ConfigError(f"mono.output must be one of {VALUE_KINDS} or null, got {output!r}")
        require_package("torch", model_kind)
        _hide_broken_torchvision()
        transformers = require_package("transformers", model_kind)
        source = str(weights)
        local = Path(source).exists()
        if local and not (Path(source) / "config.json").is_file():
            raise MissingFileError(f"mono.weights={source}: no config.json there; expected a "
                                   "transformers checkpoint directory")
        kwargs = {"local_files_only": not allow_download}
        try:
            config = transformers.AutoConfig.from_pretrained(source, **kwargs)
        except OSError as exc:
            hint = "" if local or allow_download else " (set mono.allow_download=true to fetch it)"
            raise MissingFileError(f"mono.weights={source}: cannot load a transformers "
                                   f"checkpoint{hint}: {exc}") from None
        if config.model_type not in MODEL_TYPES[model_kind]:
            raise ConfigError(f"mono.weights={source} holds a '{config.model_type}' model, but "
                              f"mono.kind={model_kind} expects model_type {MODEL_TYPES[model_kind]}")
        try:
            self._processor = transformers.AutoImageProcessor.from_pretrained(source, **kwargs)
        except OSError as exc:
            raise MissingFileError(f"mono.weights={source}: no image processor "
                                   f"(preprocessor_config.json): {exc}") from None
        self._model = transformers.AutoModelForDepthEstimation.from_pretrained(source, **kwargs)
        self._model.to(device).eval()
        self._device = device
        self.metric = getattr(config, "depth_estimation_type", "relative") == "metric"
        self.kind = output or ("depth" if self.metric else "disparity")
        self.name = model_kind
        self.weights = source

    def predict(self, image: np.ndarray, frame) -> np.ndarray:
        import torch

        pixels = to_pixels(image)
        inputs = self._processor(images=pixels, return_tensors="pt")
        with torch.no_grad():
            pred = self._model(pixel_values=inputs["pixel_values"].to(self._device)).predicted_depth
            pred = torch.nn.functional.interpolate(pred[:, None], size=image.shape[:2],
                                                   mode="bilinear", align_corners=False)
        return pred[0, 0].float().cpu().numpy()

    def describe(self) -> dict:
        return {**super().describe(), "weights": self.weights}
