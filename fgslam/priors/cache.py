"""Predict each frame's prior once per run: `<cache_dir>/mono_priors/NNNNN.npy`.

`cache_dir` is the run directory. Beside the arrays, `meta.json` records what produced them
(the prior's describe()); a cache made by a different prior is refused rather than mixed in.
Writes are atomic (tmp file + rename), so an interrupted run never leaves a torn file.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from fgslam.rundir import RunDir, RunDirError

from .base import MonoPrior, PriorOutput, check_image


class CachedPrior:
    def __init__(self, prior: MonoPrior, cache_dir: str | Path):
        self.prior = prior
        self.folder = Path(cache_dir) / RunDir.mono_priors
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = self.folder / "meta.json"
        described = prior.describe()
        if meta.is_file():
            stored = json.loads(meta.read_text())
            if stored != json.loads(json.dumps(described)):
                raise RunDirError(f"{meta}: cache was made by {stored}, not by the configured "
                                  f"prior {described}; use another run directory or delete it")
        else:
            _atomic_write(meta, lambda f: f.write(json.dumps(described, indent=1).encode()))

    # the wrapped prior's declarations, so a CachedPrior stands in for it
    kind = property(lambda self: self.prior.kind)
    metric = property(lambda self: self.prior.metric)
    simulated = property(lambda self: self.prior.simulated)

    def describe(self) -> dict:
        return self.prior.describe()

    def path_for(self, index: int) -> Path:
        return self.folder / f"{int(index):05d}.npy"

    def __call__(self, image: np.ndarray, frame=None) -> PriorOutput:
        if frame is None:
            raise ValueError("CachedPrior needs the frame: its index names the cache file")
        image = check_image(image)
        path = self.path_for(frame.index)
        if path.is_file():
            value = np.load(path)
            if value.shape != image.shape[:2]:
                raise RunDirError(f"{path}: cached prior is {value.shape}, image is "
                                  f"{image.shape[:2]}; the run directory holds another resolution")
            return PriorOutput(value, self.kind, self.metric, self.simulated)
        out = self.prior(image, frame)
        _atomic_write(path, lambda f: np.save(f, out.value))
        return out


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)
