"""Standard 3DGS PLY export / import (the layout of the original 3DGS, which common viewers open).

Vertex properties, all float32: `x y z nx ny nz f_dc_0..2 f_rest_0..44 opacity scale_0..2 rot_0..3`
with scales as log-scales, opacity as a logit and rot as an unnormalised wxyz quaternion. `f_rest`
is channel-major (all 15 R coefficients, then G, then B), as 3DGS writes it. Nothing else: readers that
take fixed-size records (the original 3DGS viewer reads 62 floats per Gaussian) and the original
`load_ply` (which asserts 45 `f_rest`) need exactly these, so a map of a lower SH degree (the mapper's
default is 0) is written padded with zero coefficients up to degree 3. `load_ply` gives the map back
at the degree it is asked for, by default at that of its highest band holding a nonzero coefficient: a
padded file reads back as the map it was written from (a band of zeros adds nothing to a colour). Each
Gaussian's keyframe (its anchor) goes to the sidecar `<name>.anchor.npy` (int32, vertex order), which
`load_ply` reads back. `save_points` writes coloured points (the sparse cloud trainers start from).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from mapping.atomic import atomic_path
from mapping.gaussians import GaussianModel
from mapping.sh import MAX_DEGREE, num_coefficients


def _property_names(num_rest: int) -> list[str]:
    return (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
            + [f"f_rest_{i}" for i in range(3 * num_rest)] + ["opacity"]
            + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])


def save_ply(path: str | Path, model: GaussianModel, sh_degree: int = MAX_DEGREE) -> Path:
    """Write `model` with `sh_degree` bands (its own coefficients, zeros above them: the default 3 is what
    the original 3DGS code and viewer read), and its anchors' sidecar."""
    if sh_degree < model.sh_degree:
        raise ValueError(f"save_ply: sh_degree={sh_degree} would drop coefficients of a degree-{model.sh_degree} map")
    p = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.params.items()}
    n = len(model)
    num_rest = num_coefficients(sh_degree) - 1
    padded = np.zeros((n, num_rest, 3), np.float32)
    padded[:, :p["sh_rest"].shape[1]] = p["sh_rest"]
    rest = padded.transpose(0, 2, 1).reshape(n, -1)                 # (N, 3 * num_rest) channel-major
    columns = np.concatenate([p["means"], np.zeros((n, 3), np.float32), p["sh_dc"], rest,
                              p["opacity_logits"][:, None], p["log_scales"], p["quats"]], axis=1)
    names = _property_names(num_rest)
    vertices = np.empty(n, dtype=[(name, "f4") for name in names])
    for i, name in enumerate(names):
        vertices[name] = columns[:, i]
    path = Path(path)
    with atomic_path(anchor_path(path)) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, model.anchor.numpy().astype(np.int32))
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(vertices, "vertex")], text=False).write(str(tmp))
    return path


def save_points(path: str | Path, points: np.ndarray, colors: np.ndarray) -> Path:
    """Points (N, 3) with uint8 colours (N, 3) as a binary PLY of `x y z red green blue` vertices."""
    vertices = np.empty(len(points), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                            ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, axis in enumerate("xyz"):
        vertices[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertices[channel] = colors[:, i]
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(vertices, "vertex")], text=False).write(str(tmp))
    return Path(path)


def anchor_path(ply_path: str | Path) -> Path:
    """The sidecar holding the anchors of the Gaussians in `ply_path` (gaussians.ply -> gaussians.anchor.npy)."""
    ply_path = Path(ply_path)
    return ply_path.with_name(ply_path.stem + ".anchor.npy")


def _anchors(path: Path, vertex, n: int) -> torch.Tensor:
    """The sidecar's anchors; an `anchor` vertex property (older files); else -1 (another tool's file)."""
    sidecar = anchor_path(path)
    if sidecar.is_file():
        anchor = np.load(sidecar)
        if anchor.shape != (n,):
            raise ValueError(f"{sidecar}: {anchor.shape[0] if anchor.ndim else 0} anchors for {n} Gaussians in {path}")
        return torch.from_numpy(anchor.astype(np.int64))
    if "anchor" in vertex.data.dtype.names:
        return torch.from_numpy(np.asarray(vertex["anchor"], np.int64))
    return torch.full((n,), -1, dtype=torch.int64)


def load_ply(path: str | Path, sh_degree: int | None = None) -> GaussianModel:
    """Read a 3DGS PLY (ours or another tool's: anchors are -1 without a sidecar) at `sh_degree` (the map's
    own, which its zero padding does not tell when its top bands are zero too), by default at the degree of
    its highest nonzero SH band."""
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
    needed = degree                                  # the highest band holding a nonzero coefficient
    while needed > 0 and not rest[:, :, num_coefficients(needed - 1) - 1:].any():   # zero padding
        needed -= 1
    if sh_degree is None:
        sh_degree = needed
    if not needed <= sh_degree <= degree:
        raise ValueError(f"{path}: SH bands 0..{degree}, nonzero up to band {needed}: cannot be read at "
                         f"degree {sh_degree}")
    degree = sh_degree
    rest = rest[:, :, :num_coefficients(degree) - 1]
    model = GaussianModel(sh_degree=degree)
    params = {"means": stack(["x", "y", "z"]),
              "log_scales": stack([f"scale_{i}" for i in range(3)]),
              "quats": stack([f"rot_{i}" for i in range(4)]),
              "opacity_logits": stack(["opacity"])[:, 0],
              "sh_dc": stack([f"f_dc_{i}" for i in range(3)]),
              "sh_rest": rest.transpose(1, 2).contiguous()}
    model.replace(params, _anchors(path, vertex, n))
    return model
