"""Everything a session writes into its run directory (DESIGN "CLI and outputs").

The trajectory and keyframes in TUM format, the Gaussian map as a standard 3DGS PLY plus the small
`map_state.npz` (scene scale, SH degree, per-keyframe exposure) that re-rendering it needs, a TSDF mesh, the
proxy depths, sample renders, the rerun recording and `run_info.json` (timings and counters that
`fgslam eval` cannot recompute). Each file is written atomically. The writers read a `RunRecord`: what a
session has made (fgslam/session/__init__.py `Session.record`).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fgslam.console import LOG, stage
from fgslam.pixels import to_pixels
from fgslam.rundir import RunDir
from fgslam.runtime.files import atomic_path, save_npy
from fgslam.runtime.profiling import peak_rss_mb

SAMPLE_RENDERS = 6


@dataclass
class RunRecord:
    """What the writers need of a run: where it goes, the frames' timestamps and camera, the map and the
    proxy depths (the map and its fusion, or none: tracking only), how to close the recording, and the
    counters of `run_info.json`."""

    run_dir: Path
    progress: bool
    timestamps: np.ndarray          # of every dataset frame
    camera: object                  # fgslam.data.Camera of the frames' images
    mapper: object | None           # mapping.mapper.Mapper; None: tracking only
    fused: dict                     # keyframe id -> fgslam.session.map_follower.KeptProxy
    close_recording: Callable[[], None] | None
    start: float                    # time.perf_counter() when the run started
    frames_done: int
    frames_total: int               # frames the dataset holds
    dropped: list[int]              # frames a realtime source dropped
    keyframe_frames: list[int]
    timings: dict[str, float]       # seconds per stage
    rejected_updates: int           # frontend and backend together
    uninformative: list[int]
    backend: dict                   # Backend.metrics(); {} without a backend
    mono_simulated: bool
    intrinsics: dict | None         # how the intrinsics were obtained (fgslam/tracking/self_calibration.py)
    frame_log: object               # fgslam.runtime.profiling.FrameLog

    @property
    def has_map(self) -> bool:
        return self.mapper is not None and self.mapper.num_gaussians > 0


def write_outputs(record: RunRecord, result, status: dict) -> dict:
    """The whole run directory of a run that has completed; returns its `run_info.json`."""
    run_dir, progress = record.run_dir, record.progress
    with stage("writing the trajectory and proxy depths", progress):
        write_trajectory(record, result)
        write_proxy_depths(record)
    if record.has_map:
        write_map(record, run_dir)
        write_mesh(record, run_dir)
        with stage("renders", progress):
            write_renders(record, run_dir)
    return write_run_info(record, status)


def write_partial(record: RunRecord, result, status: dict, outputs: bool = True) -> dict:
    """What a run that stopped early has finished: the trajectory of the frames tracked (when `result`
    exists), the proxy depths and map so far, the recording, then `run_info.json` with `status`. Each
    part on its own, so one that fails (the state that failed may be broken) does not take the others;
    no mesh or renders, which would cost the time the user wanted back. `outputs=False`: run_info only."""
    parts = []
    if outputs:
        if result is not None:
            parts.append(("trajectory", write_trajectory, record, result))
        parts.append(("proxy depths", write_proxy_depths, record))
        if record.has_map:
            parts.append(("map", write_map, record, record.run_dir))
        if record.close_recording is not None:
            parts.append(("recording", record.close_recording))
    failed = []
    for what, fn, *args in parts:
        try:
            fn(*args)
        except Exception:
            LOG.error("could not write the %s of the partial run", what, exc_info=True)
            failed.append(what)
    return write_run_info(record, {**status, "not_written": failed} if failed else status)


def write_trajectory(record: RunRecord, result) -> None:
    run = RunDir(record.run_dir)
    run.write_trajectory(result.timestamps, result.poses)
    run.write_keyframes(record.timestamps[result.keyframe_indices], result.keyframe_poses)


def write_proxy_depths(record: RunRecord) -> None:
    for k, fused in list(record.fused.items()):
        save_npy(RunDir(record.run_dir).proxy_depth_file(k), fused.depth)


def write_run_info(record: RunRecord, status: dict) -> dict:
    info = {**run_info(record), **status}
    RunDir(record.run_dir).write_run_info(info)
    return info


def write_map(record: RunRecord, run_dir: Path) -> None:
    save_map(record.mapper, run_dir, record.progress)


def save_map(mapper, run_dir: Path, progress: bool) -> None:
    """`gaussians.ply` and the `map_state.npz` (scene scale, SH degree, per-keyframe exposure) re-rendering it
    needs (mapping.mapper.Mapper.save)."""
    with stage("writing the map", progress) as s:
        RunDir(run_dir).write_map(mapper)
        s.note(f"{mapper.num_gaussians} Gaussians")


def write_mesh(record: RunRecord, run_dir: Path) -> None:
    from mapping.tsdf import mapper_mesh, save_mesh

    mapper, c = record.mapper, record.camera
    poses = [kf.T_wc for kf in mapper.keyframes.values()]
    with stage("mesh", record.progress, len(poses), "view") as s:
        mesh = mapper_mesh(mapper, s.each(poses), tuple(float(v) for v in c.intrinsics), c.width, c.height)
        if not len(mesh.triangles):      # PLY cannot hold an empty mesh; eval says "no mesh.ply was written"
            LOG.warning("no %s: the map covers too few pixels of its keyframes to fuse a surface", RunDir.mesh)
            return
        save_mesh(RunDir(run_dir).mesh, mesh)
        s.note(f"{len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")


def colorize(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """uint8 BGR turbo colour map of `values` (0 stays black: invalid)."""
    scaled = np.clip((values - vmin) / max(vmax - vmin, 1e-12), 0, 1)
    image = cv2.applyColorMap(to_pixels(scaled), cv2.COLORMAP_TURBO)
    image[values <= 0] = 0
    return image


def to_bgr8(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(to_pixels(rgb), cv2.COLOR_RGB2BGR)


def write_image(path: Path, image: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"could not write {path}")


def write_render_pair(path: Path, rendered, image) -> None:
    """A render beside its input image, both (3, H, W) float tensors in [0, 1]: the PNG of renders/."""
    write_image(path, np.hstack([to_bgr8(rendered.permute(1, 2, 0).numpy()), to_bgr8(image.permute(1, 2, 0).numpy())]))


def write_renders(record: RunRecord, run_dir: Path) -> None:
    """A few keyframes: render | input, proxy depth | multi-view weight (renders/kf_NNNNN_*.png)."""
    mapper, c, run = record.mapper, record.camera, RunDir(run_dir)
    ids = sorted(mapper.keyframes)
    picks = sorted(set(ids[int(i)] for i in np.linspace(0, len(ids) - 1, min(SAMPLE_RENDERS, len(ids)))))
    for k in picks:
        kf = mapper.keyframes[k]
        out = mapper.render(kf.T_wc, kf.intrinsics, c.width, c.height, kf_id=k)
        write_render_pair(run.render_file(k), out.color, kf.image)
        fused = record.fused.get(k)
        if fused is not None:
            valid = fused.depth[fused.depth > 0]
            hi = float(np.percentile(valid, 98)) if valid.size else 1.0
            depth_img = colorize(fused.depth, 0.0, hi)
            weight_img = colorize(fused.w_mv + 1e-6, 0.0, 1.0)
            write_image(run.render_file(k, RunDir.PROXY_RENDER), np.hstack([depth_img, weight_img]))


def run_info(record: RunRecord) -> dict:
    """Timings and counters that `fgslam eval` cannot recompute (the status keys come from the caller)."""
    runtime = time.perf_counter() - record.start
    return {
        "interrupted": False,
        "frames_processed": record.frames_done,
        "frames_total": record.frames_total,
        "frames_dropped": len(record.dropped),        # pipeline.realtime: tracking fell behind them
        "dropped_frames": list(record.dropped),
        "keyframe_frames": list(record.keyframe_frames),
        "runtime_s": runtime,
        "fps": record.frames_done / runtime if runtime > 0 else None,
        "timings_s": dict(record.timings),
        "rejected_updates": record.rejected_updates,
        "uninformative_frames": list(record.uninformative),
        "backend": record.backend,
        "mono_simulated": record.mono_simulated,
        "intrinsics": record.intrinsics,
        "fused_keyframes": sorted(record.fused),
        "peak_rss_mb": peak_rss_mb(),
        **record.frame_log.as_dict(),
    }
