"""`metrics.json` and `report.md` of a run directory, from its files alone.

`fgslam eval DIR` and the end of `fgslam run` both call `evaluate_run_dir`, so a re-evaluation
reproduces the run's numbers: the trajectory, keyframes, Gaussian map (`gaussians.ply` +
`map_state.npz`), mesh and proxy depths are read back, GT comes from the dataset named in
`config.yaml`. A metric that cannot be computed is null, with its reason in `null_reasons`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from fgslam.console import progress_enabled, stage
from fgslam.data import dataset_from_config, read_ahead
from fgslam.eval import depth as depth_metrics
from fgslam.eval.image import lpips_or_none, psnr, ssim
from fgslam.eval.relative import relative_errors
from fgslam.eval.trajectory import AlignmentError, align_trajectories, ate
from fgslam.rundir import COMPLETE, INTERRUPTED, RUNNING, RunDir, RunDirError, read_status
from fgslam.rundir.report import write_report
from fgslam.settings import settings_from
from fgslam.settings.sections import EvalSettings
from mapping.config import MapperConfig

METRIC_KEYS = ("ate_rmse_m", "ate_rmse_kf_m", "ate_static_m", "are_rmse_deg", "are_orient_rmse_deg", "rpe_trans_m_s",
               "rpe_rot_deg_s", "rpe_frame_trans_m", "jitter_ratio", "psnr_kf",
               "ssim_kf", "lpips_kf", "psnr_heldout", "ssim_heldout", "lpips_heldout", "depth_l1_m", "proxy_depth_l1_m",
               "mesh_acc_m", "mesh_comp_m", "mesh_comp_ratio", "num_frames", "num_keyframes", "num_gaussians",
               "map_size_mb", "runtime_s", "fps", "rejected_updates", "uninformative_frames", "fusion_mode", "flow",
               "pose_source", "mono_prior")
HELDOUT_EVERY = 5


class Evaluation:
    def __init__(self, run_dir: Path, progress: bool, dataset=None):
        self.rundir, self.progress = RunDir(run_dir), progress
        self.cfg = self.rundir.read_config()
        self.eval = settings_from(self.cfg["eval"], EvalSettings, "eval")
        self.mapping = settings_from(self.cfg["mapping"], MapperConfig, "mapping")
        self.info = self.rundir.read_run_info()
        self.dataset = dataset_from_config(self.cfg) if dataset is None else dataset
        self.metrics: dict = {key: None for key in METRIC_KEYS}
        self.reasons: dict[str, str] = {}
        self.kf_frames = self.info["keyframe_frames"]
        self.scale: float | None = None

    def null(self, keys, reason: str) -> None:
        for key in keys:
            self.reasons[key] = reason

    def run(self) -> dict:
        m = self.metrics
        m.update(num_frames=self.info["frames_processed"], num_keyframes=len(self.kf_frames),
                 runtime_s=self.info["runtime_s"], fps=self.info["fps"],
                 rejected_updates=self.info["rejected_updates"],
                 uninformative_frames=len(self.info.get("uninformative_frames", [])),
                 fusion_mode=self.cfg["fusion"]["mode"],
                 flow=self.cfg["tracking"]["flow"], pose_source=self.cfg["tracking"]["source"],
                 mono_prior=self.cfg["mono"]["kind"] + (" (SIMULATED from GT depth)"
                                                         if self.info.get("mono_simulated") else ""))
        with stage("eval trajectory", self.progress) as s:
            self.trajectory()
            if m["ate_rmse_m"] is not None:
                s.note(f"ATE {100 * m['ate_rmse_m']:.2f} cm")
        with stage("eval proxy depth", self.progress):
            self.proxy_depth()
        if self.rundir.map.exists():
            self.rendering()
            with stage("eval mesh", self.progress):
                self.mesh()
        else:
            self.null(["psnr_kf", "ssim_kf", "lpips_kf", "psnr_heldout", "ssim_heldout", "lpips_heldout",
                       "depth_l1_m", "mesh_acc_m", "mesh_comp_m", "mesh_comp_ratio", "num_gaussians",
                       "map_size_mb"], f"mapping was disabled (no {RunDir.map})" if not self.mapping.enabled
                      else f"the run stopped before it had a map (no {RunDir.map})")
        m["backend"] = self.info.get("backend", {})
        m["intrinsics"] = intrinsics_summary(self.info.get("intrinsics"))
        m["null_reasons"] = {k: v for k, v in self.reasons.items() if m.get(k) is None}
        if run_status(self.info) != COMPLETE:
            m["partial"] = partial_note(self.info)
        return m

    # ----------------------------------------------------------------------------- trajectory
    def trajectory(self) -> None:
        keys = ["ate_rmse_m", "ate_rmse_kf_m", "ate_static_m", "are_rmse_deg", "are_orient_rmse_deg", "rpe_trans_m_s",
                "rpe_rot_deg_s", "rpe_frame_trans_m", "jitter_ratio"]
        if not self.dataset.has_gt_pose:
            self.null(keys, "the dataset has no GT poses")
            return
        gt = self._gt_trajectory()
        align, max_diff = self.eval.align, self.eval.max_diff
        est_file = self.rundir.trajectory
        try:
            result = ate(str(est_file), gt, align=align, max_diff=max_diff)
        except AlignmentError as exc:      # too few poses for an alignment (a run stopped after a few frames)
            self.null(keys, f"no {align} alignment: {exc}")
            return
        self.metrics.update(ate_rmse_m=result["ate_rmse_m"], ate_static_m=result["ate_static_m"],
                            are_rmse_deg=result["are_rmse_deg"], are_orient_rmse_deg=result["are_orient_rmse_deg"])
        self.scale = result["scale"]
        self.aligned = align_trajectories(str(est_file), gt, align, max_diff)   # for the mesh and the plot
        self.alignment = self.aligned.alignment
        relative, reasons = relative_errors(self.aligned)
        self.metrics.update(relative)
        self.reasons.update(reasons)
        if len(self.kf_frames) >= 3:
            self.metrics["ate_rmse_kf_m"] = ate(str(self.rundir.keyframes), gt, align=align,
                                                max_diff=max_diff)["ate_rmse_m"]
        else:
            self.null(["ate_rmse_kf_m"], "fewer than 3 keyframes")

    def _gt_trajectory(self):
        poses = self.dataset.gt_poses()
        known = np.isfinite(poses).all(axis=(1, 2))
        return self.dataset.timestamps[known], poses[known]

    # ---------------------------------------------------------------------------------- depth
    def proxy_depth(self) -> None:
        files = self.rundir.proxy_depths()
        if not files:
            self.null(["proxy_depth_l1_m"], f"no {RunDir.proxy_depth}/ in the run directory (mapping disabled, or a "
                      "refined map's folder: the run's own holds them)")
            return
        if not self.dataset.has_gt_depth or self.scale is None:
            self.null(["proxy_depth_l1_m"], "needs GT depth and a Sim(3) scale from GT poses")
            return
        errors = []
        for path, frame in zip(files.values(), read_ahead(self.dataset, [self.kf_frames[k] for k in files])):
            if frame.depth is not None:
                errors.append(_masked_l1(np.load(path).astype(np.float32), frame.depth, self.scale))
        self.metrics["proxy_depth_l1_m"] = float(np.mean(errors)) if errors else None

    # ------------------------------------------------------------------------------ rendering
    def rendering(self) -> None:
        mapper = self.rundir.read_map(self.cfg["mapping"])
        self.mapper = mapper
        self.metrics["num_gaussians"] = mapper.num_gaussians
        self.metrics["map_size_mb"] = self.rundir.map.stat().st_size / 2 ** 20
        kf_ts, kf_poses = self.rundir.read_keyframes()
        ts, poses = self.rundir.read_trajectory()
        heldout = heldout_frames(len(ts), self.kf_frames)
        mapped = mapper.exposures.params   # an interrupted run has keyframes it never mapped
        kf_scores = self._score([(f, kf_poses[k], k) for k, f in enumerate(self.kf_frames) if k in mapped],
                                "keyframes")
        held_scores = self._score([(i, poses[i], None) for i in heldout], "held-out")
        for suffix, scores in (("kf", kf_scores), ("heldout", held_scores)):
            if not scores["psnr"]:
                self.null([f"psnr_{suffix}", f"ssim_{suffix}", f"lpips_{suffix}"], "no frames to render")
                continue
            self.metrics[f"psnr_{suffix}"] = float(np.mean(scores["psnr"]))
            self.metrics[f"ssim_{suffix}"] = float(np.mean(scores["ssim"]))
            if scores["lpips_reason"]:
                self.null([f"lpips_{suffix}"], scores["lpips_reason"])
            else:
                self.metrics[f"lpips_{suffix}"] = float(np.mean(scores["lpips"]))
        if kf_scores["depth"]:
            self.metrics["depth_l1_m"] = float(np.mean(kf_scores["depth"]))
        else:
            self.null(["depth_l1_m"], "needs GT depth and a Sim(3) scale from GT poses")

    def _score(self, views, label: str) -> dict:
        c = self.dataset.camera
        scores = {"psnr": [], "ssim": [], "lpips": [], "depth": [], "lpips_reason": None}
        with stage(f"eval {label}", self.progress, len(views), "view") as s:
            for (_, pose, kf_id), frame in zip(s.each(views), read_ahead(self.dataset, [v[0] for v in views])):
                out = self.mapper.render(pose, c.intrinsics, c.width, c.height, kf_id=kf_id)
                rendered = out.color.permute(1, 2, 0).numpy()
                scores["psnr"].append(psnr(rendered, frame.image))
                scores["ssim"].append(ssim(rendered, frame.image))
                value, reason = lpips_or_none(rendered, frame.image, self.eval.lpips_net)
                scores["lpips_reason"] = scores["lpips_reason"] or reason
                if value is not None:
                    scores["lpips"].append(value)
                if kf_id is not None and frame.depth is not None and self.scale is not None:
                    scores["depth"].append(_masked_l1(out.depth.numpy(), frame.depth, self.scale))
        return scores

    # ----------------------------------------------------------------------------------- mesh
    def mesh(self) -> None:
        keys = ["mesh_acc_m", "mesh_comp_m", "mesh_comp_ratio"]
        gt_mesh = getattr(self.dataset, "gt_mesh", None)
        if gt_mesh is None or not self.rundir.mesh.exists():
            self.null(keys, "the dataset ships no GT mesh" if gt_mesh is None else f"no {RunDir.mesh} was written")
            return
        if self.scale is None:
            self.null(keys, "needs a Sim(3) alignment from GT poses")
            return
        import open3d as o3d

        from fgslam.eval.mesh import mesh_metrics

        mesh = o3d.io.read_triangle_mesh(str(self.rundir.mesh))
        if len(mesh.triangles) == 0:
            self.null(keys, "the TSDF mesh is empty")
            return
        mesh.vertices = o3d.utility.Vector3dVector(self.alignment.apply_points(np.asarray(mesh.vertices)))
        result = mesh_metrics(mesh, str(gt_mesh), threshold=self.eval.mesh_threshold,
                              num_samples=self.eval.mesh_samples)
        self.metrics.update(result)


def heldout_frames(num_frames: int, kf_frames) -> list[int]:
    """The frames the held-out scores render: every HELDOUT_EVERY-th frame that is no keyframe."""
    keyframes = set(kf_frames)
    return [i for i in range(num_frames) if i not in keyframes][::HELDOUT_EVERY]


def _masked_l1(est: np.ndarray, gt: np.ndarray, scale: float) -> float:
    """L1 of scale * est against GT on pixels where both are valid (holes are not charged here:
    coverage is what completion and PSNR measure)."""
    mask = (est > 0) & np.isfinite(est) & (gt > 0) & np.isfinite(gt)
    if not mask.any():
        return float("nan")
    return depth_metrics.depth_l1(np.where(mask, est, 0), np.where(mask, gt, 0), scale)


def intrinsics_summary(record: dict | None) -> dict | None:
    """How the run's intrinsics were obtained (fgslam/tracking/self_calibration.py), without the search's profiles."""
    if record is None:
        return None
    return {k: record[k] for k in ("source", "native", "determined", "uncertainty", "reason") if k in record}


def run_status(info: dict) -> str:
    """run_info.json's status; folders written before it existed say only whether they were interrupted."""
    return info.get("status") or (INTERRUPTED if info.get("interrupted") else COMPLETE)


def partial_note(info: dict) -> str:
    """How a run that did not complete ended, for metrics.json and the report."""
    cause = info.get("signal") or info.get("error") or "unknown cause"
    return (f"{run_status(info)} during {info.get('stopped_at', 'an unknown stage')} ({cause}), "
            f"{info.get('frames_processed', 0)} of {info.get('frames_total', '?')} frames tracked")


def check_run_dir(run_dir: Path) -> None:
    """Raise RunDirError (one line) unless `run_dir` is a run folder that can be evaluated: complete,
    or stopped (interrupted, failed) after tracking at least one frame."""
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: no such run directory")
    run = RunDir(run_dir)
    for path in (run.config, run.run_info):
        if not path.is_file():
            raise RunDirError(f"{path}: missing, not an fgslam run directory")
    info = read_status(run_dir)
    if not info:
        raise RunDirError(f"{run.run_info}: not valid JSON (a damaged run directory)")
    if info.get("status") == RUNNING:
        raise RunDirError(f"{run_dir}: the run never finished (killed, or still running, during "
                          f"{info.get('stage', 'start-up')}, pid {info.get('pid')}): nothing to evaluate")
    if not run.trajectory.is_file():
        reason = partial_note(info) if run_status(info) != COMPLETE else "missing"
        raise RunDirError(f"{run.trajectory}: {reason}; no trajectory to evaluate")
    try:
        cfg = yaml.safe_load(run.config.read_text())      # as written: base.yaml's defaults would hide a gap
    except yaml.YAMLError as exc:
        raise RunDirError(f"{run.config}: not valid YAML ({' '.join(str(exc).split())})") from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("data"), dict):
        raise RunDirError(f"{run.config}: not the config of an fgslam run (no data section)")
    missing = [key for key in ("keyframe_frames", "frames_processed", "runtime_s") if key not in info]
    if missing:
        raise RunDirError(f"{run.run_info}: lacks {', '.join(missing)} (a damaged run directory)")


def evaluate_run_dir(run_dir: Path, progress: bool = True, dataset=None) -> dict:
    """Recompute and write `metrics.json` and `report.md` of `run_dir`; returns the metrics.

    `dataset`: the run's own dataset as `dataset_from_config` gave it, when the caller still holds
    it (the run itself: re-opening would redo the rolling-shutter rate pass); else it is opened from
    the run's config.yaml."""
    run_dir = Path(run_dir)
    check_run_dir(run_dir)
    evaluation = Evaluation(run_dir, progress_enabled(progress), dataset)
    metrics = evaluation.run()
    RunDir(run_dir).write_metrics(metrics)
    write_report(run_dir, metrics, evaluation)
    return metrics
