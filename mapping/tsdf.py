"""A triangle mesh of the map by TSDF fusion of rendered depths (open3d VoxelBlockGrid).

The voxel size is a fraction of the scene scale (median depth of the first keyframe), because a
monocular map has no metric scale; the truncation is a few voxels. Only pixels the map covers
(alpha >= `min_alpha`) are fused, so holes stay holes instead of becoming walls at depth zero.
"""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from mapping.atomic import atomic_path


def tsdf_mesh(views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], intrinsics,
              width: int, height: int, voxel_size: float, truncation_voxels: float = 4.0,
              max_depth: float | None = None) -> o3d.geometry.TriangleMesh:
    """Fuse `views`, each `(color HxWx3 float in [0,1], depth HxW (0 = skip), T_wc 4x4)`, into a
    mesh; depths beyond `max_depth` (default: 100x the median of the first view) are skipped, and so
    are views that touch no voxel; the mesh is empty when no view does.

    Uses open3d's tensor `VoxelBlockGrid`: the legacy `ScalableTSDFVolume` of the open3d 0.20
    wheel returns empty meshes for valid input (even one flat view of a plane).
    """
    if not voxel_size > 0:
        raise ValueError(f"tsdf_mesh: voxel_size must be > 0, got {voxel_size}")
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    K = o3c.Tensor(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), o3c.float64)
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)), voxel_size=float(voxel_size), block_resolution=8,
        block_count=1000, device=o3c.Device("CPU:0"))      # the block hash map grows as needed
    fused = 0
    for color, depth, T_wc in views:
        depth = np.ascontiguousarray(depth, dtype=np.float32)
        if depth.shape != (height, width):
            raise ValueError(f"tsdf_mesh: depth has shape {depth.shape}, expected {(height, width)}")
        if not (depth > 0).any():
            continue
        if max_depth is None:
            max_depth = 100.0 * float(np.median(depth[depth > 0]))
        depth_image = o3d.t.geometry.Image(o3c.Tensor(depth))
        color_image = o3d.t.geometry.Image(o3c.Tensor(
            np.ascontiguousarray(np.clip(color, 0.0, 1.0), dtype=np.float32)))
        extrinsic = o3c.Tensor(np.linalg.inv(np.asarray(T_wc, dtype=np.float64)), o3c.float64)
        try:
            blocks = grid.compute_unique_block_coordinates(depth_image, K, extrinsic, 1.0, float(max_depth),
                                                           float(truncation_voxels))
        except RuntimeError as error:      # a view of a few scattered pixels may touch no voxel block
            if "No block is touched" not in str(error):
                raise
            continue
        fused += 1
        grid.integrate(blocks, depth_image, color_image, K, K, extrinsic, 1.0, float(max_depth),
                       float(truncation_voxels))
    if not fused:
        return o3d.geometry.TriangleMesh()
    mesh = grid.extract_triangle_mesh(weight_threshold=0.5).to_legacy()
    mesh.compute_vertex_normals()
    return mesh


def mapper_mesh(mapper, poses: Iterable[np.ndarray], intrinsics, width: int, height: int,
                voxel_fraction: float = 0.01, min_alpha: float = 0.5) -> o3d.geometry.TriangleMesh:
    """Render `mapper` from every pose and fuse the renders; voxel = fraction x scene scale."""
    if mapper.scene_scale is None:
        raise ValueError("mapper_mesh: the mapper has no keyframes yet")

    def views():
        for T_wc in poses:
            out = mapper.render(T_wc, intrinsics, width, height)
            depth = out.depth.numpy() * (out.alpha.numpy() >= min_alpha)
            yield out.color.permute(1, 2, 0).numpy(), depth, T_wc

    return tsdf_mesh(views(), intrinsics, width, height, voxel_fraction * mapper.scene_scale)


def save_mesh(path: str | Path, mesh: o3d.geometry.TriangleMesh) -> Path:
    """Write `mesh` (e.g. mesh.ply) atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh):
            raise OSError(f"{path}: open3d could not write the mesh")
    return path
