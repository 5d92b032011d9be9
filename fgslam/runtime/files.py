"""Atomic writes for run-directory outputs.

A run directory must never hold a half-written file: a crash or Ctrl-C during a write leaves the
previous version in place. Everything is written to a temporary file in the same folder and renamed
over the target (rename is atomic on POSIX within one filesystem); `atomic_path` itself lives in
`mapping.atomic` because `mapping/` cannot import `fgslam`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mapping.atomic import atomic_path


def write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, data: dict) -> Path:
    return write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def save_npy(path: str | Path, array: np.ndarray) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, array)
    return Path(path)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
