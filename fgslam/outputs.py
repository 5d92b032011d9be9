"""Everything a session writes into its run directory (DESIGN "CLI and outputs").

The trajectory and keyframes in TUM format, the Gaussian map as a standard 3DGS PLY plus the small
`map_state.npz` (scene scale, SH degree, per-keyframe exposure) that re-rendering it needs, a TSDF mesh, the
proxy depths, sample renders, the rerun recording and `run_info.json` (timings and counters that
`fgslam eval` cannot recompute). Each file is written atomically.
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from fgslam.console import LOG, stage
from fgslam.pixels import to_pixels
from fgslam.profiling import peak_rss_mb
from fgslam.rundir import RunDir
from fgslam.runio import atomic_path, save_npy

SAMPLE_RENDERS = 6


def write_outputs(session, result, status: dict) -> dict:
    """The whole run directory of a run that has completed; returns its `run_info.json`."""
    run_dir, progress = session.run_dir, session.progress
    with stage("writing the trajectory and proxy depths", progress):
        write_trajectory(session, result)
        write_proxy_depths(session)
    if session.mapper is not None and session.mapper.num_gaussians:
        write_map(session, run_dir)
        write_mesh(session, run_dir)
        with stage("renders", progress):
            write_renders(session, run_dir)
    return write_run_info(session, status)


def write_partial(session, result, status: dict, outputs: bool = True) -> dict:
    """What a run that stopped early has finished: the trajectory of the frames tracked (when `result`
    exists), the proxy depths and map so far, the recording, then `run_info.json` with `status`. Each
    part on its own, so one that fails (the state that failed may be broken) does not take the others;
    no mesh or renders, which would cost the time the user wanted back. `outputs=False`: run_info only."""
    parts = []
    if outputs:
        if result is not None:
            parts.append(("trajectory", write_trajectory, session, result))
        parts.append(("proxy depths", write_proxy_depths, session))
        if session.mapper is not None and session.mapper.num_gaussians:
            parts.append(("map", write_map, session, session.run_dir))
        if session.viz is not None:
            parts.append(("recording", session.viz.close))
    failed = []
    for what, fn, *args in parts:
        try:
            fn(*args)
        except Exception:
            LOG.error("could not write the %s of the partial run", what, exc_info=True)
            failed.append(what)
    return write_run_info(session, {**status, "not_written": failed} if failed else status)


def write_trajectory(session, result) -> None:
    run = RunDir(session.run_dir)
    run.write_trajectory(result.timestamps, result.poses)
    run.write_keyframes(session.dataset.timestamps[result.keyframe_indices], result.keyframe_poses)


def write_proxy_depths(session) -> None:
    for k, fused in list(session.fused.items()):
        save_npy(RunDir(session.run_dir).proxy_depth_file(k), fused.depth)


def write_run_info(session, status: dict) -> dict:
    info = {**run_info(session), **status}
    RunDir(session.run_dir).write_run_info(info)
    return info


def write_map(session, run_dir: Path) -> None:
    save_map(session.mapper, run_dir, session.progress)


def save_map(mapper, run_dir: Path, progress: bool) -> None:
    """`gaussians.ply` and the `map_state.npz` (scene scale, SH degree, per-keyframe exposure) re-rendering it
    needs (mapping.mapper.Mapper.save)."""
    with stage("writing the map", progress) as s:
        RunDir(run_dir).write_map(mapper)
        s.note(f"{mapper.num_gaussians} Gaussians")


def write_mesh(session, run_dir: Path) -> None:
    from mapping.tsdf import mapper_mesh, save_mesh

    mapper, c = session.mapper, session.camera
    poses = [kf.T_wc for kf in mapper.keyframes.values()]
    with stage("mesh", session.progress, len(poses), "view") as s:
        mesh = mapper_mesh(mapper, s.each(poses), session.intrinsics, c.width, c.height)
        if not len(mesh.triangles):      # PLY cannot hold an empty mesh; eval says "no mesh.ply was written"
            LOG.warning("no %s: the map covers too few pixels of its keyframes to fuse a surface", RunDir.mesh)
            return
        save_mesh(RunDir(run_dir).mesh, mesh)
        s.note(f"{len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")


def colorize(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """uint8 BGR turbo colour map of `values` (0 stays black: invalid)."""
    scaled = np.clip((values - vmin) / max(vmax - vmin, 1e-12), 0, 1)
    image = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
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


def write_renders(session, run_dir: Path) -> None:
    """A few keyframes: render | input, proxy depth | multi-view weight (renders/kf_NNNNN_*.png)."""
    mapper, c, run = session.mapper, session.camera, RunDir(run_dir)
    ids = sorted(mapper.keyframes)
    picks = sorted(set(ids[int(i)] for i in np.linspace(0, len(ids) - 1, min(SAMPLE_RENDERS, len(ids)))))
    for k in picks:
        kf = mapper.keyframes[k]
        out = mapper.render(kf.T_wc, kf.intrinsics, c.width, c.height, kf_id=k)
        write_render_pair(run.render_file(k), out.color, kf.image)
        fused = session.fused.get(k)
        if fused is not None:
            valid = fused.depth[fused.depth > 0]
            hi = float(np.percentile(valid, 98)) if valid.size else 1.0
            depth_img = colorize(fused.depth, 0.0, hi)
            weight_img = colorize(fused.w_mv + 1e-6, 0.0, 1.0)
            write_image(run.render_file(k, RunDir.PROXY_RENDER), np.hstack([depth_img, weight_img]))


def run_info(session) -> dict:
    """Timings and counters that `fgslam eval` cannot recompute (the status keys come from the caller)."""
    runtime = time.perf_counter() - session.start
    backend = session.backend.metrics() if session.backend is not None else {}
    return {
        "interrupted": False,
        "frames_processed": session.frames_done,
        "frames_total": len(session.dataset),
        "frames_dropped": len(session.dropped),        # pipeline.realtime: tracking fell behind them
        "dropped_frames": list(session.dropped),
        "keyframe_frames": [kf.frame for kf in session.tracker.graph.keyframes],
        "runtime_s": runtime,
        "fps": session.frames_done / runtime if runtime > 0 else None,
        "timings_s": dict(session.timings),
        "rejected_updates": int(session.tracker.rejected) + int(backend.get("rejected_updates", 0)),
        "uninformative_frames": list(session.uninformative),
        "backend": backend,
        "mono_simulated": bool(getattr(session.prior, "simulated", False)),
        "intrinsics": session.intrinsics_record,
        "fused_keyframes": sorted(session.fused),
        "peak_rss_mb": peak_rss_mb(),
        **session.frame_log.as_dict(),
    }
