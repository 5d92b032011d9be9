"""Standard 3DGS PLY export / import (the layout of the original 3DGS, which common viewers open).

Vertex properties, all float32: `x y z nx ny nz f_dc_0..2 f_rest_0.. opacity scale_0..2 rot_0..3`
with scales as log-scales, opacity as a logit and rot as an unnormalised wxyz quaternion. `f_rest`
is channel-major (all R coefficients, then G, then B), as 3DGS writes it. One extra int32 property,
`anchor`, keeps each Gaussian's keyframe; viewers ignore properties they do not know.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from mapping.atomic import atomic_path
from mapping.gaussians import GaussianModel


def _property_names(num_rest: int) -> list[str]:
    return (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
            + [f"f_rest_{i}" for i in range(3 * num_rest)] + ["opacity"]
            + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])


def save_ply(path: str | Path, model: GaussianModel) -> Path:
    p = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.params.items()}
    n = len(model)
    rest = p["sh_rest"].transpose(0, 2, 1).reshape(n, -1)          # (N, 3 * (K - 1)) channel-major
    columns = np.concatenate([p["means"], np.zeros((n, 3), np.float32), p["sh_dc"], rest,
                              p["opacity_logits"][:, None], p["log_scales"], p["quats"]], axis=1)
    names = _property_names(p["sh_rest"].shape[1])
    dtype = [(name, "f4") for name in names] + [("anchor", "i4")]
    vertices = np.empty(n, dtype=dtype)
    for i, name in enumerate(names):
        vertices[name] = columns[:, i]
    vertices["anchor"] = model.anchor.numpy().astype(np.int32)
    path = Path(path)
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(vertices, "vertex")], text=False).write(str(tmp))
    return path


def load_ply(path: str | Path) -> GaussianModel:
    """Read a 3DGS PLY (ours or another tool's; `anchor` defaults to -1 when absent)."""
    path = Path(path)
    try:
        vertex = PlyData.read(str(path))["vertex"]
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable 3DGS PLY with a 'vertex' element ({exc})") from None
    names = set(vertex.data.dtype.names)
    num_rest_values = sum(1 for name in names if name.startswith("f_rest_"))
    if num_rest_values % 3:
        raise ValueError(f"{path}: {num_rest_values} f_rest_* properties is not a multiple of 3")
    num_rest = num_rest_values // 3
    degree = math.isqrt(num_rest + 1) - 1
    if (degree + 1) ** 2 != num_rest + 1:
        raise ValueError(f"{path}: {num_rest + 1} SH coefficients per channel is not (d+1)^2")
    required = [n for n in _property_names(num_rest) if n not in ("nx", "ny", "nz")]
    missing = [n for n in required if n not in names]
    if missing:
        raise ValueError(f"{path}: missing vertex properties {missing}")

    def stack(keys):
        return torch.from_numpy(np.stack([np.asarray(vertex[k], np.float32) for k in keys], axis=1))

    n = len(vertex.data)
    rest = (stack([f"f_rest_{i}" for i in range(3 * num_rest)]) if num_rest
            else torch.zeros(n, 0)).reshape(n, 3, num_rest)
    model = GaussianModel(sh_degree=degree)
    params = {"means": stack(["x", "y", "z"]),
              "log_scales": stack([f"scale_{i}" for i in range(3)]),
              "quats": stack([f"rot_{i}" for i in range(4)]),
              "opacity_logits": stack(["opacity"])[:, 0],
              "sh_dc": stack([f"f_dc_{i}" for i in range(3)]),
              "sh_rest": rest.transpose(1, 2).contiguous()}
    anchor = (torch.from_numpy(np.asarray(vertex["anchor"], np.int64)) if "anchor" in names
              else torch.full((n,), -1, dtype=torch.int64))
    model.replace(params, anchor)
    return model
