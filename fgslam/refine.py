"""`fgslam refine RUN`: a finished run's map trained again at the camera's resolution, poses optionally too.

The streaming map is fitted at the mapping resolution (320x240 for TUM) for tens of steps per keyframe;
this stage fits it against the keyframes (or every frame but the held-out ones) at the resolution the
footage has, for a step and a time budget (mapping/refine.py). Its result is a run directory of its own,
`RUN/refined` by default: config.yaml at the refinement's resolution, the refined trajectory and keyframes,
the map, sample renders, metrics.json and report.md. So `fgslam eval`, `export` and `view` read it as they
read any run, and the run's own files stay as they were. `refine.json` beside them records the settings,
the steps, the time and, for comparison, the run's own map scored against the same images: rendered at
the run's resolution and upsampled (what a user of the run had), and rendered at this resolution.

With the poses refined, a frame that was not refined itself (a non-keyframe, when only keyframes are)
moves with the keyframe nearest to it in the sequence, so the trajectory and the map stay together.
"""
from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fgslam.console import LOG, result, run_log, stage
from fgslam.data import dataset_from_config, read_ahead
from fgslam.errors import one_line
from fgslam.eval.image import psnr
from fgslam.eval.run import check_run_dir, evaluate_run_dir, heldout_frames
from fgslam.pixels import to_pixels
from fgslam.rundir import COMPLETE, FAILED, INTERRUPTED, RunDir, RunDirError, claim_run_dir
from fgslam.rundir.outputs import SAMPLE_RENDERS, save_map, write_render_pair
from fgslam.runtime.files import write_json
from fgslam.settings import settings_from
from fgslam.settings.sections import RefinementSettings


def refine_settings(run_cfg: dict, **overrides) -> RefinementSettings:
    """The `refine:` section that applies: the run's own config.yaml's (read by `RunDir.read_config`: a run written
    before the section existed has base.yaml's), then the caller's non-None `overrides`; checked as a config is
    (ConfigError naming the key)."""
    section = {**run_cfg["refine"], **{k: v for k, v in overrides.items() if v is not None}}
    return settings_from(section, RefinementSettings, "refine")


def native_size_config(run_cfg: dict) -> dict:
    """A copy of a run's config whose frames are the camera's own size (no `data.size` / `data.pixels`: the
    dataset's native intrinsics, undistorted and rectified as the run's were)."""
    cfg = copy.deepcopy(run_cfg)
    cfg["data"]["size"], cfg["data"]["pixels"] = None, None
    return cfg


def refine_run(run_dir, out=None, overwrite: bool = False, progress: bool = True, iterations: int | None = None,
               **overrides) -> Path:
    """Refine the map of `run_dir` (see the module docstring); returns the refined run directory.
    `iterations`: steps in all (default: refine.iterations_per_view x the views); `overrides`: keys of the
    `refine:` section (resolution, poses, lr_pose, views, iterations_per_view, budget_s)."""
    run_dir = Path(run_dir).expanduser().resolve()
    check_run_dir(run_dir)
    run = RunDir(run_dir)
    if not run.map.is_file() or not run.map_state.is_file():
        raise RunDirError(f"{run_dir}: no {RunDir.map} / {RunDir.map_state} (a tracking-only run?): no map to refine")
    run_cfg = run.read_config()
    info = run.read_run_info()
    settings = refine_settings(run_cfg, **overrides)
    cfg = native_size_config(run_cfg) if settings.resolution == "native" else copy.deepcopy(run_cfg)
    out = claim_run_dir(out or run.refined, None, overwrite)
    cfg["out"], cfg["refine"] = str(out), dataclasses.asdict(settings)
    RunDir(out).write_config(cfg)
    with run_log(out):
        try:
            _refine_into(out, run_dir, run_cfg, cfg, info, settings, iterations, progress)
        except BaseException as error:     # the folder says how it ended; a new refinement replaces it unasked
            interrupted = isinstance(error, KeyboardInterrupt)
            RunDir(out).write_run_info({"status": INTERRUPTED if interrupted else FAILED,
                                        "interrupted": interrupted, "stopped_at": "refinement",
                                        "error": one_line(error), "frames_processed": 0})
            raise
    return out


def _refine_into(out: Path, run_dir: Path, run_cfg: dict, cfg: dict, info: dict, settings: RefinementSettings,
                 iterations: int | None, progress: bool) -> None:
    """The refinement itself, writing into the claimed folder `out`."""
    from mapping.refine import Refinement, RefineSettings

    LOG.info("refining %s -> %s (%s)", run_dir, out, settings, extra={"console": False})
    run, refined = RunDir(run_dir), RunDir(out)
    dataset = dataset_from_config(cfg)
    camera = dataset.camera
    kf_frames = info["keyframe_frames"]
    times, frame_poses = run.read_trajectory()
    kf_times, kf_poses = run.read_keyframes()
    mapper = run.read_map(run_cfg["mapping"])
    sources = _sources(kf_frames, len(frame_poses), set(mapper.exposures.params), settings.views)
    views = _views(dataset, sources, [kf_poses[s.keyframe] if s.keyframe is not None else frame_poses[s.frame]
                                      for s in sources], mapper, progress)
    refinement = Refinement(mapper, views, RefineSettings(
        iterations=round(settings.iterations_per_view * len(views)) if iterations is None else iterations,
        budget_s=settings.budget_s, refine_poses=settings.poses == "refine", lr_pose=settings.lr_pose),
        seed=run_cfg["seed"])
    with stage(f"refinement at {camera.width}x{camera.height}", progress, refinement.settings.iterations) as s:
        report = refinement.run(on_step=s.step)
        s.note(f"{report.steps} steps in {report.seconds:.0f} s, loss {report.loss_first:.4f} -> "
               f"{report.loss_last:.4f}" + (" (time budget reached)" if report.stopped_by_budget else ""))
    poses = refinement.poses()
    for source in sources:
        if source.keyframe is None:     # the refinement's own exposures: the saved map keeps the keyframes'
            mapper.exposures.params.pop(source.view_id)
    new_kf_poses = np.stack([poses.get(k, T) for k, T in enumerate(kf_poses)])
    own = {s.frame: poses[s.view_id] for s in sources if s.keyframe is None}
    refined.write_keyframes(kf_times, new_kf_poses)
    refined.write_trajectory(times, _follow(frame_poses, kf_frames, kf_poses, new_kf_poses, own))
    save_map(mapper, out, progress)
    with stage("renders", progress):
        _write_renders(mapper, camera, sources, views, poses, out)
    before = _scores_of_the_run(run_dir, run_cfg, dataset, kf_frames, kf_poses, frame_poses, progress)
    record = {"refined_from": str(run_dir), "settings": cfg["refine"], "resolution": [camera.width, camera.height],
              "views": len(views), "steps": report.steps, "seconds": report.seconds,
              "stopped_by_budget": report.stopped_by_budget, "loss_first_pass": report.loss_first,
              "loss_last_pass": report.loss_last, "run_map": before}
    write_json(refined.refine_record, record)
    refined.write_run_info({**info, "status": COMPLETE, "refine": record,
                            "runtime_s": info["runtime_s"] + report.seconds,
                            "fps": info["frames_processed"] / (info["runtime_s"] + report.seconds)})
    metrics = evaluate_run_dir(out, progress=progress, dataset=dataset)
    result(comparison_table(run_dir, metrics, record))


@dataclass
class _Source:
    """What one refinement view is in the run: its view id, frame index and keyframe index (None: another frame)."""
    view_id: int
    frame: int
    keyframe: int | None


def _sources(kf_frames: list[int], num_frames: int, mapped: set, which: str) -> list[_Source]:
    """The keyframes the map holds an exposure for; with `which == "all"` also every other frame but the
    held-out ones (view id: number of keyframes + frame index, apart from every keyframe's)."""
    sources = [_Source(k, f, k) for k, f in enumerate(kf_frames) if k in mapped]
    if which == "all":
        skip = set(kf_frames) | set(heldout_frames(num_frames, kf_frames))
        sources += [_Source(len(kf_frames) + i, i, None) for i in range(num_frames) if i not in skip]
    return sources


def _views(dataset, sources: list[_Source], poses: list[np.ndarray], mapper, progress: bool):
    """The refinement's views at the dataset's resolution. A frame that is no keyframe gets an exposure of its
    own, started from its nearest keyframe's (the refinement trains it; the saved map does not keep it)."""
    from mapping.refine import RefineView

    keyframes = [s for s in sources if s.keyframe is not None]
    for source in sources:
        if source.keyframe is None:
            nearest = min(keyframes, key=lambda kf: abs(kf.frame - source.frame))
            mapper.exposures.add(source.view_id, trainable=False, value=mapper.exposures.params[nearest.view_id])
    views = []
    with stage("reading the views", progress, len(sources), "view") as s:
        for (source, pose), frame in zip(s.each(list(zip(sources, poses))),
                                         read_ahead(dataset, [src.frame for src in sources])):
            # 8-bit: a quarter of the memory per view
            pixels = torch.from_numpy(np.ascontiguousarray(to_pixels(frame.image).transpose(2, 0, 1)))
            views.append(RefineView(source.view_id, pixels, pose, dataset.camera.intrinsics))
    return views


def _follow(poses: np.ndarray, kf_frames: list[int], kf_before: np.ndarray, kf_after: np.ndarray,
            own: dict[int, np.ndarray]) -> np.ndarray:
    """Every frame's pose after the refinement: its own where it was a view (`own`: frame -> pose), else
    moved with its nearest keyframe (T_after = K_after K_before^-1 T_before)."""
    kf_frames = np.asarray(kf_frames)
    out = np.array(poses, dtype=np.float64)
    for i in range(len(out)):
        if i in own:
            out[i] = own[i]
            continue
        k = int(np.argmin(np.abs(kf_frames - i)))
        out[i] = kf_after[k] @ np.linalg.inv(kf_before[k]) @ poses[i]
    return out


def _write_renders(mapper, camera, sources: list[_Source], views, poses: dict, out: Path) -> None:
    """A few keyframes at the refinement's resolution: render | input (renders/kf_NNNNN_render.png)."""
    keyframes = [(s, v) for s, v in zip(sources, views) if s.keyframe is not None]
    picks = sorted(set(int(i) for i in np.linspace(0, len(keyframes) - 1, min(SAMPLE_RENDERS, len(keyframes)))))
    for source, view in (keyframes[i] for i in picks):
        rendered = mapper.render(poses[source.view_id], camera.intrinsics, camera.width, camera.height,
                                 kf_id=source.view_id).color
        write_render_pair(RunDir(out).render_file(source.keyframe), rendered, view.target)


def _scores_of_the_run(run_dir: Path, run_cfg: dict, dataset, kf_frames, kf_poses, poses, progress: bool) -> dict:
    """The run's own map against the refinement's images, keyframes and held-out frames (fgslam eval's
    choice): rendered at the run's resolution and upsampled bilinearly, and rendered at this resolution."""
    run = RunDir(run_dir)
    mapper = run.read_map(run_cfg["mapping"])
    native, small = dataset.camera, dataset_from_config(run_cfg, rectify=False).camera
    aspect_kept = abs(small.width / native.width - small.height / native.height) < 1e-3
    views = [(f, kf_poses[k], k) for k, f in enumerate(kf_frames) if k in mapper.exposures.params]
    views += [(i, poses[i], None) for i in heldout_frames(len(poses), kf_frames)]
    scores = {("kf" if k is not None else "heldout", kind): [] for _, _, k in views for kind in ("up", "native")}
    with stage("scoring the run's own map", progress, len(views), "view") as s:
        for (_, pose, kf_id), frame in zip(s.each(views), read_ahead(dataset, [v[0] for v in views])):
            key = "kf" if kf_id is not None else "heldout"
            direct = mapper.render(pose, native.intrinsics, native.width, native.height, kf_id=kf_id).color
            scores[key, "native"].append(psnr(direct.permute(1, 2, 0).numpy(), frame.image))
            if aspect_kept:
                low = mapper.render(pose, small.intrinsics, small.width, small.height, kf_id=kf_id).color
                up = torch.nn.functional.interpolate(low[None], size=(native.height, native.width), mode="bilinear",
                                                     align_corners=False)[0].clamp(0, 1)
                scores[key, "up"].append(psnr(up.permute(1, 2, 0).numpy(), frame.image))
    record = {"resolution": [small.width, small.height]}
    for (key, kind), values in scores.items():
        name = f"psnr_{key}_" + ("upsampled" if kind == "up" else "rendered_at_this_resolution")
        record[name] = float(np.mean(values)) if values else None
    if not aspect_kept:
        record["upsampled_note"] = "the run's frames are a crop of these (another aspect ratio): no upsampled score"
    record["ate_rmse_m"] = run.read_metrics().get("ate_rmse_m") if run.metrics.is_file() else None
    return record


def comparison_table(run_dir: Path, metrics: dict, record: dict) -> str:
    """The run's map and the refined one side by side (what `fgslam refine` prints)."""
    before = record["run_map"]
    width, height = record["resolution"]
    small = "x".join(str(v) for v in before["resolution"])

    def cell(value, scale=1.0, digits=2):
        return "-" if value is None else f"{scale * value:.{digits}f}"

    rows = [("run's map at " + small + ", upsampled", before.get("psnr_kf_upsampled"),
             before.get("psnr_heldout_upsampled"), before.get("ate_rmse_m")),
            (f"run's map rendered at {width}x{height}", before.get("psnr_kf_rendered_at_this_resolution"),
             before.get("psnr_heldout_rendered_at_this_resolution"), before.get("ate_rmse_m")),
            (f"refined ({record['steps']} steps, {record['seconds']:.0f} s)", metrics.get("psnr_kf"),
             metrics.get("psnr_heldout"), metrics.get("ate_rmse_m"))]
    lines = [f"refinement of {run_dir} against {width}x{height} images:",
             "| map | PSNR keyframes (dB) | PSNR held-out (dB) | ATE (cm) |", "| --- | --- | --- | --- |"]
    lines += [f"| {name} | {cell(kf)} | {cell(held)} | {cell(ate, 100)} |" for name, kf, held, ate in rows]
    return "\n".join(lines)
