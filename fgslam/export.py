"""`fgslam export RUN --to colmap|nerfstudio`: a run's poses, frames and map for the tools that train
3DGS / splatfacto / gsplat on known poses.

Both formats get the frames as the run saw them (resized, cropped, undistorted, rolling-shutter
rectified: `images/NNNNN.png`), so the run's pinhole intrinsics hold for them as they are, and one
image per row of `trajectory.txt`. The map's Gaussian centres (opacity >= `MIN_OPACITY`) with their
base colour become the sparse points the trainers start from.
- colmap: a text model in `sparse/0/` (`cameras.txt` one PINHOLE camera, `images.txt` world-to-camera
  poses with no 2-D observations, `points3D.txt` the points without tracks), `images/` beside it.
- nerfstudio: `transforms.json` (camera-to-world in the OpenGL convention nerfstudio uses: camera x
  right, y up, looking down -z) and `sparse_pc.ply`, the points it initialises splatfacto from.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement
from scipy.spatial.transform import Rotation

from fgslam.config import saved_config
from fgslam.console import stage
from fgslam.data import dataset_from_config
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.errors import UsageError
from fgslam.outputs import to_bgr8, write_image
from fgslam.rundir import RunDirError
from fgslam.runio import atomic_path, write_json, write_text
from mapping.sh import SH_C0

FORMATS = ("colmap", "nerfstudio")
MIN_OPACITY = 0.1
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])   # flip the camera's y and z axes


def export_run(run_dir: str | Path, to: str, out: str | Path | None = None, progress: bool = True) -> Path:
    """Write run `run_dir` in format `to` (FORMATS) into `out` (default RUN/export-<format>); returns it."""
    run_dir = Path(run_dir)
    if to not in FORMATS:
        raise UsageError(f"export: --to {to}: expected one of {', '.join(FORMATS)}")
    for name in ("config.yaml", "trajectory.txt"):
        if not (run_dir / name).is_file():
            raise RunDirError(f"{run_dir / name}: missing, not an fgslam run directory")
    out = Path(out) if out is not None else run_dir / f"export-{to}"
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    dataset = dataset_from_config(saved_config(run_dir / "config.yaml"))
    names = _write_frames(dataset, len(poses), out / "images", progress)
    points, colors = map_points(run_dir / "gaussians.ply")
    camera = dataset.camera
    if to == "colmap":
        write_colmap(out / "sparse" / "0", camera, poses, names, points, colors)
    else:
        write_nerfstudio(out, camera, poses, names, points, colors)
    return out


def _write_frames(dataset, count: int, folder: Path, progress: bool) -> list[str]:
    names = []
    with stage("export frames", progress, count, "frame") as s:
        for i in s.each(range(count)):
            names.append(f"{i:05d}.png")
            write_image(folder / names[-1], to_bgr8(dataset[i].image))
    return names


def map_points(ply_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 3) and uint8 base colours (N, 3) of the map's Gaussians with opacity >= MIN_OPACITY
    (none when the run had no map)."""
    if not ply_path.is_file():
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    v = PlyData.read(str(ply_path))["vertex"]
    keep = 1.0 / (1.0 + np.exp(-np.asarray(v["opacity"], np.float64))) >= MIN_OPACITY
    points = np.stack([v["x"], v["y"], v["z"]], axis=1)[keep].astype(np.float64)
    dc = np.stack([v["f_dc_0"], v["f_dc_1"], v["f_dc_2"]], axis=1)[keep]
    colors = np.clip(np.round((0.5 + SH_C0 * dc) * 255), 0, 255).astype(np.uint8)
    return points, colors


def write_colmap(folder: Path, camera, poses: np.ndarray, names: list[str], points, colors) -> None:
    """COLMAP's text model (cameras.txt, images.txt, points3D.txt) of one PINHOLE camera."""
    fx, fy, cx, cy = (float(v) for v in camera.intrinsics)
    write_text(folder / "cameras.txt", "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
               f"1 PINHOLE {camera.width} {camera.height} {fx!r} {fy!r} {cx!r} {cy!r}\n")
    lines = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "# POINTS2D[] (none: poses from SLAM)"]
    for image_id, (T_wc, name) in enumerate(zip(poses, names), start=1):
        T_cw = np.linalg.inv(T_wc)
        qx, qy, qz, qw = Rotation.from_matrix(T_cw[:3, :3]).as_quat().tolist()
        tx, ty, tz = T_cw[:3, 3].tolist()
        lines += [f"{image_id} {qw!r} {qx!r} {qy!r} {qz!r} {tx!r} {ty!r} {tz!r} 1 {name}", ""]
    write_text(folder / "images.txt", "\n".join(lines) + "\n")
    rows = [f"{k} {x!r} {y!r} {z!r} {r} {g} {b} 0.0" for k, ((x, y, z), (r, g, b))
            in enumerate(zip(points.tolist(), colors.tolist()), start=1)]
    write_text(folder / "points3D.txt", "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]\n" + "".join(
        row + "\n" for row in rows))


def write_nerfstudio(folder: Path, camera, poses: np.ndarray, names: list[str], points, colors) -> None:
    """nerfstudio's transforms.json (OPENCV model with zero distortion: the frames are undistorted)."""
    fx, fy, cx, cy = (float(v) for v in camera.intrinsics)
    vertices = np.empty(len(points), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                            ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, axis in enumerate("xyz"):
        vertices[axis] = points[:, i]
    for i, channel in enumerate(("red", "green", "blue")):
        vertices[channel] = colors[:, i]
    with atomic_path(folder / "sparse_pc.ply") as tmp:
        PlyData([PlyElement.describe(vertices, "vertex")], text=False).write(str(tmp))
    frames = [{"file_path": f"images/{name}", "transform_matrix": (T_wc @ OPENCV_TO_OPENGL).tolist()}
              for T_wc, name in zip(poses, names)]
    write_json(folder / "transforms.json", {
        "camera_model": "OPENCV", "w": camera.width, "h": camera.height, "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "ply_file_path": "sparse_pc.ply", "frames": frames})
