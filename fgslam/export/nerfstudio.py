"""nerfstudio's `transforms.json` and `sparse_pc.ply` of an export."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.export.frames import pixel_corner_intrinsics
from fgslam.runtime.files import write_json
from mapping.ply import save_points

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])   # flip the camera's y and z axes


def write_nerfstudio(folder: Path, camera, poses: np.ndarray, names: list[str], points, colors,
                     depths: list[str] | None = None) -> None:
    """transforms.json (OPENCV model with zero distortion: the frames are undistorted) and the sparse points;
    `depths`: each frame's depth image (a path relative to `folder`), or None."""
    fx, fy, cx, cy = pixel_corner_intrinsics(camera)
    save_points(folder / "sparse_pc.ply", points, colors)
    frames = [{"file_path": f"images/{name}", "transform_matrix": (T_wc @ OPENCV_TO_OPENGL).tolist()}
              for T_wc, name in zip(poses, names)]
    for frame, depth in zip(frames, depths or []):
        frame["depth_file_path"] = depth
    write_json(folder / "transforms.json", {
        "camera_model": "OPENCV", "w": camera.width, "h": camera.height, "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy,
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "ply_file_path": "sparse_pc.ply", "frames": frames})
