"""Import torchvision's RAFT module even where ``import torchvision`` itself fails.

The PyPI torchvision wheel is a CUDA build: its compiled ops (``torchvision/_C.so``) link
libtorch_cuda, which a CPU torch lacks, and ``torchvision/__init__`` then dies registering meta
kernels for those missing ops ("operator torchvision::nms does not exist"). RAFT itself is plain
Python over torch (``torchvision/models/optical_flow/raft.py``) and needs none of the compiled ops.
So: try the normal import first (it works wherever torchvision matches torch); if it fails, drop
the half-imported modules and register a bare package object for ``torchvision`` whose search path
is the installed package folder, so its submodules import from the real files without running
``torchvision/__init__``. Later ``import torchvision.<sub>`` calls in the process get that same
package object (the top-level names of ``torchvision/__init__`` are then absent).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


def raft_module() -> types.ModuleType:
    """``torchvision.models.optical_flow.raft``, through the package shim when needed."""
    if importlib.util.find_spec("torchvision") is None:
        raise ImportError("raft flow needs torchvision: pip install --no-deps torchvision==0.28.0")
    try:
        return importlib.import_module("torchvision.models.optical_flow.raft")
    except (ImportError, RuntimeError, OSError) as err:
        first_error = err
    for name in [n for n in sys.modules if n == "torchvision" or n.startswith("torchvision.")]:
        del sys.modules[name]
    spec = importlib.util.find_spec("torchvision")
    package = types.ModuleType("torchvision")
    package.__path__ = list(spec.submodule_search_locations)
    package.__file__ = spec.origin
    package.__spec__ = spec
    sys.modules["torchvision"] = package
    try:
        return importlib.import_module("torchvision.models.optical_flow.raft")
    except Exception as err:
        del sys.modules["torchvision"]
        raise ImportError(f"cannot import torchvision's RAFT: {first_error}; "
                          f"without torchvision/__init__: {err}") from err
