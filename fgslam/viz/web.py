"""`fgslam view RUN --web`: a finished run in the browser, served by viser.

viser rather than rerun's web viewer: viser draws the map as Gaussian splats (depth-sorted and
alpha-blended, as the run's rasterizer draws them; nerfstudio and gsplat show their maps with it), where
rerun has points and ellipsoids only; its page is a static bundle inside the wheel, so it works with no
network; and it reads the run's own files, so a run made with `viz.rerun=off` can be looked at too.

The scene, in the run's world frame (the first camera's: x right, y down, z forward, so up is -y):
  /map               every Gaussian of gaussians.ply: covariance R diag(s^2) R^T, base colour (SH degree 0),
                     opacity (no map for a tracking-only run)
  /trajectory        trajectory.txt's camera centres as a polyline
  /keyframes/NNNNN   each keyframe's frustum (keyframes.txt pose, the run's camera) with its input frame
The first view looks from behind the first keyframe at the map's median point. The server runs until
Ctrl-C or SIGTERM, then stops (the command exits 130).
"""
from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgslam.data import dataset_from_config
from fgslam.errors import UsageError
from fgslam.eval.run import check_run_dir
from fgslam.pixels import to_pixels
from fgslam.rundir import RunDir, RunDirError

THUMBNAIL_WIDTH = 240     # pixels of a frustum's image: enough to recognise the view, small to send
FRUSTUM_SIZE = 0.025      # a frustum's depth, as a fraction of the scene's extent
TRAJECTORY_COLOR = (230, 60, 40)
KEYFRAME_COLOR = (40, 90, 200)


@dataclass
class Splats:
    """What viser's splat renderer takes, float32: centres (N, 3), covariances (N, 3, 3), RGB (N, 3) in
    [0, 1] and opacities (N, 1)."""
    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray


@dataclass
class RunScene:
    splats: Splats | None            # None: the run has no map
    positions: np.ndarray            # (F, 3) camera centres of every frame
    keyframe_poses: np.ndarray       # (K, 4, 4) T_wc
    keyframe_frames: list[int]       # input frame of each keyframe
    thumbnails: list[np.ndarray]     # uint8 RGB of each keyframe's input frame
    fov: float                       # vertical field of view of the run's camera, radians
    aspect: float                    # width / height


def splats_of_ply(path: Path) -> Splats:
    """The Gaussians of a 3DGS PLY in the form viser renders."""
    import torch

    from mapping.ply import load_ply
    from mapping.quaternion import quat_to_matrix
    from mapping.sh import sh_to_rgb

    model = load_ply(path)
    with torch.no_grad():
        g = model.activated()
        R = quat_to_matrix(g.quats)
        covariances = R @ torch.diag_embed(g.scales ** 2) @ R.transpose(1, 2)
        rgbs = sh_to_rgb(model.params["sh_dc"][:, None], torch.zeros_like(g.means)).clamp_max(1.0)
        return Splats(g.means.numpy(), covariances.numpy(), rgbs.numpy(), g.opacities[:, None].numpy())


def load_scene(run_dir: Path) -> RunScene:
    """Map, trajectory and keyframes of a finished run; the keyframes' frames from the run's dataset (the
    frames as recorded: at thumbnail size the rolling-shutter rectification would show nothing)."""
    check_run_dir(run_dir)
    run = RunDir(run_dir)
    _, poses = run.read_trajectory()
    _, keyframe_poses = run.read_keyframes()
    frames = run.read_run_info()["keyframe_frames"]
    if len(frames) != len(keyframe_poses):
        raise RunDirError(f"{run.keyframes}: {len(keyframe_poses)} keyframes, but {RunDir.run_info}'s "
                          f"keyframe_frames lists {len(frames)} (a damaged run directory)")
    dataset = dataset_from_config(run.read_config(), rectify=False)
    camera = dataset.camera
    stride = max(1, camera.width // THUMBNAIL_WIDTH)
    thumbnails = [to_pixels(dataset[frame].image[::stride, ::stride]) for frame in frames]
    return RunScene(splats=splats_of_ply(run.map) if run.map.is_file() else None, positions=poses[:, :3, 3],
                    keyframe_poses=keyframe_poses, keyframe_frames=frames, thumbnails=thumbnails,
                    fov=2.0 * float(np.arctan(camera.height / (2.0 * camera.fy))), aspect=camera.width / camera.height)


def scene_extent(scene: RunScene) -> float:
    """The diagonal of the box holding the middle 90% of the map's centres and camera centres along each axis."""
    points = scene.positions if scene.splats is None else np.concatenate([scene.positions, scene.splats.centers])
    return max(float(np.linalg.norm(np.percentile(points, 95, axis=0) - np.percentile(points, 5, axis=0))), 1e-3)


def add_scene(server, scene: RunScene) -> None:
    """The run's map, trajectory and keyframes in `server`'s scene, and the first view onto them."""
    from viser import transforms as tf

    extent = scene_extent(scene)
    server.scene.set_up_direction("-y")
    if scene.splats is not None:
        s = scene.splats
        server.scene.add_gaussian_splats("/map", centers=s.centers, covariances=s.covariances, rgbs=s.rgbs,
                                         opacities=s.opacities)
    if len(scene.positions) > 1:
        segments = np.stack([scene.positions[:-1], scene.positions[1:]], axis=1)
        server.scene.add_line_segments("/trajectory", segments, TRAJECTORY_COLOR, thickness=2.0,
                                       thickness_units="screen")
    for frame, T_wc, thumbnail in zip(scene.keyframe_frames, scene.keyframe_poses, scene.thumbnails):
        server.scene.add_camera_frustum(
            f"/keyframes/{frame:05d}", fov=scene.fov, aspect=scene.aspect, scale=FRUSTUM_SIZE * extent,
            thickness=1.5, thickness_units="screen", color=KEYFRAME_COLOR, image=thumbnail, format="jpeg",
            wxyz=tf.SO3.from_matrix(T_wc[:3, :3]).wxyz, position=T_wc[:3, 3])
    first = scene.keyframe_poses[0]
    target = scene.positions.mean(axis=0) if scene.splats is None else np.median(scene.splats.centers, axis=0)
    # behind the first keyframe and above it (its -z and -y), so its frustum and the map are both in view
    server.initial_camera.position = first[:3, 3] - 0.4 * extent * first[:3, 2] - 0.2 * extent * first[:3, 1]
    server.initial_camera.look_at = target
    server.initial_camera.fov = scene.fov


def serve(run_dir: Path, host: str, port: int) -> None:
    """Serve the run at http://HOST:PORT (the next free port if that one is taken) until interrupted."""
    scene = load_scene(Path(run_dir))
    try:
        import viser
    except ImportError:
        raise UsageError("--web needs viser, which `make install` installs (pip install 'fgslam[viewer]')") from None
    with contextlib.redirect_stdout(io.StringIO()):      # viser's banner: the line below says it all
        server = viser.ViserServer(host=host, port=port, label=f"fgslam {Path(run_dir).name}", verbose=False)
    try:
        add_scene(server, scene)
        print(f"serving {run_dir} at http://{host}:{server.get_port()} (Ctrl-C stops)", flush=True)
        while True:
            time.sleep(3600)
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
