"""Where pretrained weights are found, so an installed fgslam needs no development checkout.

Order, first hit wins:
1. the config key (`tracking.weights`, `mono.weights`): used as given, an error if it is missing;
2. each folder in `$FGSLAM_WEIGHTS` (several separated by `os.pathsep`);
3. the user cache folder, `$XDG_CACHE_HOME/fgslam/weights` (`~/.cache/fgslam/weights` without it).
Inside a folder every network has its own place (`LAYOUT`): `spynet/modelL{1..6}_F.t7`,
`pydnet/optimized_pydnet++.tflite`.
RAFT's default weights live in torch's hub cache and the transformers priors in the Hugging Face
cache: those libraries find them; `report()` says whether RAFT's are there.
"""
from __future__ import annotations

import os
from pathlib import Path

from fgslam.errors import MissingFileError

ENV = "FGSLAM_WEIGHTS"
# name -> (place inside a weights folder, config key, what must exist there)
LAYOUT = {
    "spynet": ("spynet", "tracking.weights", "modelL1_F.t7"),
    "pydnet": ("pydnet/optimized_pydnet++.tflite", "mono.weights", ""),
}


def cache_folder() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "fgslam" / "weights"


def search_folders() -> list[Path]:
    """The folders searched after the config key, in order."""
    env = [Path(p).expanduser() for p in os.environ.get(ENV, "").split(os.pathsep) if p]
    return [*env, cache_folder()]


def _present(path: Path, marker: str) -> bool:
    return (path / marker).is_file() if marker else path.is_file()


def find_weights(name: str, configured: str | Path | None = None) -> Path:
    """The weights of network `name` (a key of LAYOUT): `configured` if given, else the first search folder
    that holds them; MissingFileError naming every place looked at otherwise."""
    if configured is not None:
        return Path(configured).expanduser()
    place, key, marker = LAYOUT[name]
    candidates = [folder / place for folder in search_folders()]
    for path in candidates:
        if _present(path, marker):
            return path
    raise MissingFileError(f"{name} weights not found: set {key}, or put them at one of "
                           f"{', '.join(str(p) for p in candidates)} (${ENV} lists extra folders)")


def report() -> dict:
    """What `fgslam info` prints: per network, the weights found (null if none) and where it looked."""
    out = {}
    for name, (place, _key, marker) in LAYOUT.items():
        candidates = [folder / place for folder in search_folders()]
        found = next((p for p in candidates if _present(p, marker)), None)
        out[name] = {"found": None if found is None else str(found), "searched": [str(p) for p in candidates]}
    out["raft"] = _raft_report()
    return out


def _raft_report() -> dict:
    import torch
    hub = Path(torch.hub.get_dir()) / "checkpoints"
    found = sorted(str(p) for p in hub.glob("raft_*.pth")) if hub.is_dir() else []
    return {"found": found or None, "searched": [str(hub)]}
