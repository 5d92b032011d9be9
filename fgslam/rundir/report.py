"""What a person reads after a run: `report.md` (metrics, trajectory plot, renders, timings), the one-line
summary `fgslam run` ends with and the metrics table `fgslam eval` and `fgslam demo` print."""
from __future__ import annotations

from pathlib import Path

from fgslam.rundir import RunDir
from fgslam.runtime.files import atomic_path, write_text


def plot_trajectory(path: Path, aligned) -> None:
    """Top and side views of the Sim(3)-aligned estimate against GT."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est, gt = aligned.est_poses[:, :3, 3], aligned.gt_poses[:, :3, 3]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, (a, b), name in zip(axes, [(0, 1), (0, 2)], ["x-y", "x-z"]):
        ax.plot(gt[:, a], gt[:, b], "k-", label="ground truth")
        ax.plot(est[:, a], est[:, b], "r-", label="fgslam (aligned)")
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)


def _fmt(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def write_report(run_dir: Path, metrics: dict, evaluation) -> Path:
    run = RunDir(run_dir)
    lines = [f"# fgslam run: {run_dir.name}", ""]
    if metrics.get("partial"):
        lines += [f"**Partial run:** {metrics['partial']}.", ""]
    if "SIMULATED" in str(metrics.get("mono_prior")):
        lines += ["**The monocular prior is simulated from GT depth (benchmark mode).**", ""]
    intrinsics = metrics.get("intrinsics") or {}
    if intrinsics.get("source") in ("auto", "refined", "guessed"):
        fx, fy, cx, cy = intrinsics["native"]
        lines += [f"**Intrinsics estimated from the footage** ({intrinsics['source']}): fx = fy = {fx:.1f} px, "
                  f"principal point ({cx:.1f}, {cy:.1f}), no distortion; " +
                  (f"+-{100 * intrinsics['uncertainty']:.1f}% (1% cost band)." if intrinsics["determined"]
                   else f"**not determined**: {intrinsics['reason']}."), ""]
    lines += ["## Metrics", "", "| key | value | note |", "| --- | --- | --- |"]
    reasons = metrics.get("null_reasons", {})
    for key, value in metrics.items():
        if key in ("null_reasons", "partial"):
            continue
        lines.append(f"| `{key}` | {_fmt(value)} | {reasons.get(key, '')} |")
    lines.append("")
    if getattr(evaluation, "scale", None) is not None:
        plot_trajectory(run.trajectory_plot, evaluation.aligned)
        lines += ["## Trajectory", "", f"![trajectory against aligned GT]({RunDir.trajectory_plot})", ""]
    renders, proxies = run.render_files(), run.render_files(RunDir.PROXY_RENDER)
    if renders:
        lines += ["## Keyframes", "", "Left: render, right: input. Below: proxy depth | multi-view weight w_mv.", ""]
        for k, path in renders.items():
            for image in (path, proxies.get(k)):
                if image is not None:
                    lines.append(f"![{image.stem}]({RunDir.renders}/{image.name})")
            lines.append("")
    timings = evaluation.info.get("timings_s", {})
    if timings:
        total = evaluation.info.get("runtime_s") or sum(timings.values())
        lines += ["## Time per stage", "", "| stage | seconds | share |", "| --- | --- | --- |"]
        for stage, seconds in sorted(timings.items(), key=lambda kv: -kv[1]):
            lines.append(f"| {stage} | {seconds:.1f} | {100 * seconds / max(total, 1e-9):.0f}% |")
        lines.append("")
    return write_text(run.report, "\n".join(lines))



def summary_line(run_dir: Path, metrics: dict) -> str:
    def fmt(key, scale=1.0, unit="", digits=2):
        value = metrics.get(key)
        return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"
    return (f"done: {metrics.get('num_frames')} frames, {metrics.get('num_keyframes')} keyframes, "
            f"ATE {fmt('ate_rmse_m', 100, ' cm')}, PSNR(kf) {fmt('psnr_kf', unit=' dB')}, "
            f"{metrics.get('num_gaussians') or 0} Gaussians, {fmt('runtime_s', unit=' s', digits=0)} -> {run_dir}")


def metrics_table(metrics: dict) -> str:
    rows = [("ATE RMSE (all frames)", "ate_rmse_m", 100, "cm"), ("ATE static baseline", "ate_static_m", 100, "cm"),
            ("rotation error", "are_rmse_deg", 1, "deg"),
            ("rotation error (orientation-aligned)", "are_orient_rmse_deg", 1, "deg"),
            ("RPE translation over 1 s", "rpe_trans_m_s", 100, "cm/s"),
            ("RPE rotation over 1 s", "rpe_rot_deg_s", 1, "deg/s"),
            ("RPE translation per frame", "rpe_frame_trans_m", 1000, "mm"),
            ("jitter (second difference, x GT)", "jitter_ratio", 1, ""),
            ("PSNR keyframes", "psnr_kf", 1, "dB"),
            ("SSIM keyframes", "ssim_kf", 1, ""), ("PSNR held-out", "psnr_heldout", 1, "dB"),
            ("depth L1", "depth_l1_m", 100, "cm"), ("proxy depth L1", "proxy_depth_l1_m", 100, "cm"),
            ("keyframes", "num_keyframes", 1, ""), ("Gaussians", "num_gaussians", 1, ""),
            ("runtime", "runtime_s", 1, "s")]
    lines = ["| metric | value |", "| --- | --- |"]
    for label, key, scale, unit in rows:
        value = metrics.get(key)
        text = "null" if value is None else (f"{value * scale:.3f} {unit}".strip() if isinstance(value, float)
                                             else f"{value} {unit}".strip())
        lines.append(f"| {label} | {text} |")
    return "\n".join(lines)
