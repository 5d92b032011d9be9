"""`fgslam export RUN --to colmap|nerfstudio`: a run's poses, frames and map for the tools that train
3DGS / splatfacto / gsplat on known poses, or view the map.

Both formats get one image per row of `trajectory.txt` (`images/NNNNN.png`: undistorted, rolling-shutter
rectified, so one distortion-free pinhole camera holds for all), the map's Gaussian centres (opacity >=
`MIN_OPACITY`) with their base colour as the sparse points the trainers start from, and the map itself as
`gaussians.ply` (mapping/ply.py: degree-3 SH records, what the original 3DGS code and viewers read).
- colmap: `sparse/0/`, one PINHOLE camera, world-to-camera poses and the sparse points, in COLMAP's binary
  (`cameras.bin images.bin points3D.bin`, plus the `rigs` / `frames` files of COLMAP >= 3.12 that older
  readers ignore) and text layouts, written by pycolmap (fgslam/export/colmap.py for the 2-D observations).
- nerfstudio: `transforms.json` (camera-to-world in the OpenGL convention nerfstudio uses: camera x
  right, y up, looking down -z) and `sparse_pc.ply`, the points it initialises splatfacto from; for a run
  in metres with a map, the map's depth at each frame (`depths/NNNNN.png`, 16-bit millimetres, each frame's
  `depth_file_path`: fgslam/export/depth.py), for depth supervision.

Frames: at the run's resolution (`resolution="run"`), or the camera's own (`"native"`, intrinsics of the
native image: fgslam/refine.py `native_size_config`), read from the run's `data.path` or, for a moved
dataset, from `data`; they must be the run's frames (count and timestamps are checked against
`trajectory.txt`). `centre_principal_point` crops them so the principal point is the image centre
(fgslam/export/frames.py), for readers that ignore cx, cy (the original 3DGS keeps only a PINHOLE
camera's focal lengths and assumes the centre).

Pixel centres: fgslam's cameras (fgslam/data/base.py `Camera`) put pixel (u, v)'s centre at (u, v); the
mapper's rasterizer, COLMAP, nerfstudio, gsplat and 3DGS put it at (u + 0.5, v + 0.5), the image's top-left
corner at (0, 0). Exports speak the latter: their cx, cy and 2-D observations are fgslam's + 0.5.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.console import LOG
from fgslam.data import DatasetError, dataset_from_config
from fgslam.errors import UsageError
from fgslam.export.colmap import write_colmap
from fgslam.export.depth import DEPTH_FOLDER, METRIC_PLUGINS, is_metric, write_depths
from fgslam.export.frames import RESOLUTIONS, centred_window, window_camera, write_frames
from fgslam.export.nerfstudio import write_nerfstudio
from fgslam.pixels import to_pixels
from fgslam.refine import native_size_config
from fgslam.rundir import RunDir, RunDirError
from mapping.ply import load_ply, save_ply
from mapping.sh import SH_C0

__all__ = ["FORMATS", "MIN_OPACITY", "RESOLUTIONS", "check_frames", "export_run", "map_points"]

FORMATS = ("colmap", "nerfstudio")
MIN_OPACITY = 0.1
TIME_TOLERANCE = 1e-5     # s: trajectory.txt holds timestamps to the microsecond


def export_run(run_dir: str | Path, to: str, out: str | Path | None = None, progress: bool = True,
               data: str | Path | None = None, resolution: str = "run", centre_principal_point: bool = False) -> Path:
    """Write run `run_dir` in format `to` (FORMATS) into `out` (default RUN/export-<format>); returns it.
    `data`: the dataset's folder when it is no longer at the run's `data.path`; `resolution`: RESOLUTIONS."""
    run = RunDir(run_dir)
    if to not in FORMATS:
        raise UsageError(f"export: --to {to}: expected one of {', '.join(FORMATS)}")
    if resolution not in RESOLUTIONS:
        raise UsageError(f"export: --resolution {resolution}: expected one of {', '.join(RESOLUTIONS)}")
    for path in (run.config, run.trajectory):
        if not path.is_file():
            raise RunDirError(f"{path}: missing, not an fgslam run directory")
    cfg = run.read_config()
    if data is not None:
        cfg["data"]["path"] = str(data)
    if resolution == "native":
        cfg = native_size_config(cfg)
    times, poses = run.read_trajectory()
    model = _run_map(run.map)
    dataset = dataset_from_config(cfg)
    check_frames(dataset, times, run.trajectory)
    camera = dataset.camera
    window = centred_window(camera) if centre_principal_point else None
    if window is not None:
        camera = window_camera(camera, window)
    out = Path(out) if out is not None else run.export(to)
    names = write_frames(dataset, len(poses), out / "images", window, progress)
    points, colors = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    if model is not None:
        save_ply(out / RunDir.map, model)
        points, colors = map_points(model)
    if to == "colmap":
        write_colmap(out / "sparse" / "0", camera, poses, names, points, colors)
    else:
        depths = _metric_depths(run, cfg, model is not None, camera, poses, names, out / DEPTH_FOLDER, progress)
        write_nerfstudio(out, camera, poses, names, points, colors, depths)
    return out


def _metric_depths(run: RunDir, cfg: dict, has_map: bool, camera, poses, names, folder: Path,
                   progress: bool) -> list[str] | None:
    """The map's depth at each frame into `folder` (their paths), or None, saying why, for a run with no
    map or not in metres."""
    if not has_map:
        LOG.info("no depths: the run has no map")
        return None
    if not is_metric(cfg):
        LOG.info("no depths: the run is not in metres (tracking.source=%s, and graph.plugins holds none of %s, "
                 "which fix the scale): its depths are in an arbitrary unit", cfg["tracking"]["source"],
                 ", ".join(METRIC_PLUGINS))
        return None
    return write_depths(run.read_map(cfg["mapping"]), camera, poses, names, folder, progress)


def _run_map(path: Path):
    """The run's Gaussians (the PLY alone: the sparse points and gaussians.ply need nothing else), or None
    for a run without a map (tracking-only): its poses and frames still export."""
    if path.is_file():
        return load_ply(path)
    LOG.warning("%s: no map (a tracking-only run?): exporting the poses and frames without sparse points", path)
    return None


def check_frames(dataset, times: np.ndarray, trajectory: Path) -> None:
    """DatasetError unless the dataset's first frames are the ones `trajectory` holds a pose for (same
    count at least, same timestamps): a moved copy passes, another sequence or a partial copy does not."""
    stamps = dataset.timestamps
    if len(stamps) < len(times):
        raise DatasetError(f"{dataset.path}: {len(stamps)} frames, but {trajectory} has {len(times)} poses: "
                           "not the run's dataset (--data names the folder it was moved to)")
    wrong = np.flatnonzero(np.abs(stamps[:len(times)] - times) > TIME_TOLERANCE)
    if len(wrong):
        i = int(wrong[0])
        raise DatasetError(f"{dataset.path}: frame {i} is at t={stamps[i]:.6f} s, its pose in {trajectory} "
                           f"at t={times[i]:.6f} s: not the run's dataset (--data names the folder it was moved to)")


def map_points(model) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N, 3) and uint8 base colours (N, 3) of the map's Gaussians with opacity >= MIN_OPACITY."""
    p = {k: v.detach().numpy().astype(np.float64) for k, v in model.params.items()}
    keep = 1.0 / (1.0 + np.exp(-p["opacity_logits"])) >= MIN_OPACITY
    colors = to_pixels(0.5 + SH_C0 * p["sh_dc"][keep])
    return p["means"][keep], colors
