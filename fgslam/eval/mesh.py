"""Mesh accuracy, completion and completion ratio against a GT mesh, through open3d.

Points are sampled uniformly by area on each mesh (open3d, seeded), and each sample's distance is taken to
the *surface* of the other mesh (open3d `RaycastingScene.compute_distance`, exact point-to-triangle), not
to the other mesh's samples:
- accuracy: mean distance from predicted-mesh samples to the GT surface (is what was built right?);
- completion: mean distance from GT-mesh samples to the predicted surface (was everything built?);
- completion ratio: fraction of GT samples within `threshold` (5 cm) of the predicted surface.

Why point-to-surface: the common protocol (NICE-SLAM's) measures point-to-point against 200k samples of
the other mesh, whose ~1-2 cm spacing on a room adds a floor of its own. On the shared office0 mesh moved
rigidly by 1 cm, point-to-point reads ~9 mm where the true surface distance is ~4 mm (walls parallel to
the move stay in place; the exact value is the area mean of |n . shift|). A copy offset 1 cm along its
vertex normals is 1 cm from the original everywhere but at sharp edges, and measures ~9.7 mm. Values are
therefore slightly lower than point-to-point papers report for the same mesh. No frustum culling of the
GT mesh is done here: pass a GT mesh restricted to what the cameras saw when that matters.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import open3d as o3d

from fgslam.data.errors import DatasetError
from fgslam.errors import ConfigError, MissingFileError

MeshInput = str | os.PathLike | o3d.geometry.TriangleMesh


def load_mesh(mesh: MeshInput, what: str = "mesh") -> o3d.geometry.TriangleMesh:
    """Read a mesh file (or pass an open3d mesh through); an unreadable or empty mesh raises naming it."""
    if isinstance(mesh, o3d.geometry.TriangleMesh):
        loaded, source = mesh, f"{what} (in memory)"
    else:
        path = Path(mesh)
        if not path.is_file():
            raise MissingFileError(f"{what} file not found: {path}")
        loaded, source = o3d.io.read_triangle_mesh(str(path)), f"{what} file {path}"
    if not loaded.has_triangles() or loaded.get_surface_area() <= 0.0:
        raise DatasetError(f"{source}: expected a triangle mesh with positive surface area")
    return loaded


def sample_surface(mesh: o3d.geometry.TriangleMesh, num_samples: int, seed: int) -> np.ndarray:
    """(num_samples, 3) points uniform by area; the same seed on the same mesh gives the same points."""
    o3d.utility.random.seed(seed)
    return np.asarray(mesh.sample_points_uniformly(number_of_points=num_samples).points)


def point_to_surface_distance(points: np.ndarray, mesh: o3d.geometry.TriangleMesh) -> np.ndarray:
    """Unsigned distance from each of (N, 3) points to the nearest triangle of `mesh` (float32 precision)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    query = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)


def mesh_metrics(pred: MeshInput, gt: MeshInput, threshold: float = 0.05, num_samples: int = 200_000,
                 seed: int = 0) -> dict:
    """`mesh_acc_m`, `mesh_comp_m` (metres) and `mesh_comp_ratio` (fraction in [0, 1]) of `pred` vs `gt`."""
    if threshold <= 0 or num_samples <= 0:
        raise ConfigError(f"mesh metrics: threshold and num_samples (eval.mesh_threshold, eval.mesh_samples) must "
                          f"be > 0, got {threshold}, {num_samples}")
    pred_mesh = load_mesh(pred, "predicted mesh")
    gt_mesh = load_mesh(gt, "GT mesh")
    to_gt = point_to_surface_distance(sample_surface(pred_mesh, num_samples, seed), gt_mesh)
    to_pred = point_to_surface_distance(sample_surface(gt_mesh, num_samples, seed), pred_mesh)
    return {
        "mesh_acc_m": float(to_gt.mean()),
        "mesh_comp_m": float(to_pred.mean()),
        "mesh_comp_ratio": float(np.mean(to_pred < threshold)),
    }
