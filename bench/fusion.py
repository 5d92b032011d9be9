"""Proxy-depth fusion ablation: L1 of the four fusion modes against GT depth, split by the count n.

    .venv/bin/python -m bench.fusion --data PATH --config CONFIG [--cache FILE] [--slam] [--scale keyframe]
                                     [--json] [k=v ...]

Tracking runs once, or is read back from `--cache` (a pickle written on the first run, so fusion can be
iterated on without re-tracking). It is the frontend alone, or with `--slam` what `fgslam run
--tracking-only` does, loop closure and global BA included: the geometry the pipeline's fusion has at the
end of a run. Then, per keyframe, the proxy depth of every mode is computed
from the final graph exactly as the pipeline's fusion does (`fgslam.fusion.fuse.fusion_inputs`, then the
configured `fusion.prior_align` and `fusion.weights`), scaled by the global Sim(3) scale of the
keyframe trajectory against GT, and compared with GT depth.

Reported per mode (metres, over all keyframes' pixels pooled):
  proxy_depth_l1_m   mean |s D - D_gt| over the pixels with GT and a proxy value (coverage says how many)
  n=0 / 0<n<N / n=N  the same, split by the consistency count of the pixel
  mv pixels          every mode on exactly the pixels `mv` covers
`--scale keyframe` replaces the global scale by one scale per keyframe, median(D_gt / D_mv) on the
pixels `mv` covers, shared by every mode of that keyframe: a diagnostic for sequences whose tracker
scale drifts, where the global scale makes every mode's L1 mostly the drift (DESIGN's metric is
the default, `trajectory`).
Beside the four configured modes, the rows that separate what the weights and what the prior's
alignment contribute: `confidence_linear` (the paper's weights, configured alignment) and, when
the configured alignment is not `global`, `<mode>_global` for confidence, splatslam and mono with
DSPO's global (theta, gamma) (`splatslam_global` is Splat-SLAM's rule with Splat-SLAM's prior), and
`confidence_stable` (or `confidence_unstable` when it is on): `confidence` with the other setting of
`fusion.mono_stability`, the prior's temporal-stability damping.
"""
from __future__ import annotations

import argparse
import json
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np

from fgslam.config import load_config
from fgslam.data import dataset_from_config
from fgslam.eval.trajectory import ate
from fgslam.fusion.fuse import MODES, FusionSettings, aligned_prior, fuse_counted, fusion_inputs
from fgslam.priors import prior_from_config
from fgslam.session import stream
from fgslam.session.frontend import frontend_only
from fgslam.settings import settings_from

SPLITS = ("n0", "partial", "full")


def variants(fusion_cfg: dict) -> dict[str, tuple[str, str, str]]:
    """Rows to score: name -> (mode, weights, prior alignment); the configured four modes first.
    (`confidence_stable` / `confidence_unstable`, the other `fusion.mono_stability` setting, is added in
    `evaluate`.)"""
    weights, align = fusion_cfg["weights"], fusion_cfg["prior_align"]
    rows = {mode: (mode, weights, align) for mode in MODES}
    if weights != "linear":
        rows["confidence_linear"] = ("confidence", "linear", align)
    if align != "global":
        rows.update({f"{mode}_global": (mode, weights, "global") for mode in ("confidence", "splatslam", "mono")})
        if weights != "linear":
            rows["confidence_linear_global"] = ("confidence", "linear", "global")
    return rows


def slam_result(dataset, cfg: dict):
    """The tracker's graph after `fgslam run --tracking-only` (frontend, loop closure, final global BA): what
    the pipeline's fusion sees at the end of a run. Its outputs go to a temporary folder."""
    from fgslam.config import merge
    from fgslam.session import Session

    run_cfg = merge(cfg, {"mapping": {"enabled": False}, "viz": {"rerun": "off"}}, "bench/fusion.py --slam")
    with tempfile.TemporaryDirectory() as run_dir:
        session = Session(run_cfg, dataset, run_dir, progress=False)
        session.process_frames()
        session.finish()
        return session.tracker.result()


def tracked(dataset, cfg: dict, prior, cache: Path | None, slam: bool = False):
    """The tracking result of `dataset` (frontend only, or with `slam` the backend too), read from / written
    to the pickle `cache` when given.

    The cache stores the config it was made with; a different data, tracking, mono or (with `slam`) backend
    section is an error rather than a silently stale result."""
    key = {"data": dataset.name, "frames": len(dataset), "data_section": cfg["data"], "tracking": cfg["tracking"],
           "mono": cfg["mono"], "backend": cfg["backend"] if slam else None}
    if cache is not None and cache.is_file():
        with cache.open("rb") as f:
            stored = pickle.load(f)
        if stored["key"] != key:
            raise ValueError(f"--cache {cache}: made with another dataset/data/tracking/mono/backend config; delete it")
        return stored["result"], stored["runtime_s"]
    start = time.perf_counter()
    if slam:
        result = slam_result(dataset, cfg)
    else:
        result = stream(frontend_only(cfg), dataset, prior=prior).result
    runtime = time.perf_counter() - start
    if cache is not None:
        tmp = cache.with_suffix(".tmp")
        with tmp.open("wb") as f:
            pickle.dump({"key": key, "result": result, "runtime_s": runtime}, f)
        tmp.replace(cache)
    return result, runtime


def trajectory_scale(dataset, result) -> float:
    """Global Sim(3) scale of the keyframe trajectory onto GT (DESIGN: depth L1 after this scale)."""
    kf = result.keyframe_indices
    gt = dataset.gt_poses()
    if gt is None:
        raise ValueError(f"{dataset.name}: no GT poses, the proxy depth cannot be scaled to metres")
    stats = ate((np.asarray(dataset.timestamps)[kf], result.keyframe_poses),
                (np.asarray(dataset.timestamps)[kf], gt[kf]))
    if stats["scale"] is None:
        raise ValueError("the keyframe trajectory never moves: no Sim(3) scale")
    return float(stats["scale"])


class Accumulator:
    """Sums of |error| and pixel counts per (mode, subset), pooled over keyframes."""

    def __init__(self):
        self.err: dict[tuple[str, str], float] = {}
        self.num: dict[tuple[str, str], int] = {}

    def add(self, mode: str, subset: str, error: np.ndarray, mask: np.ndarray) -> None:
        k = (mode, subset)
        self.err[k] = self.err.get(k, 0.0) + float(error[mask].sum())
        self.num[k] = self.num.get(k, 0) + int(mask.sum())

    def mean(self, mode: str, subset: str) -> float | None:
        n = self.num.get((mode, subset), 0)
        return self.err[(mode, subset)] / n if n else None


def evaluate(dataset, cfg: dict, result, prior, scale: float | None) -> tuple[dict, dict]:
    """Per-mode L1 statistics over every keyframe with GT depth; also pixel totals per split.

    `scale`: the global scale to metres, or None for one scale per keyframe (`--scale keyframe`)."""
    acc = Accumulator()
    totals = {"gt": 0, **{s: 0 for s in SPLITS}}
    rows = variants(cfg["fusion"])
    kfs = result.graph.keyframes
    for k, kf in enumerate(kfs):
        gt = dataset[kf.frame].depth
        if gt is None:
            continue
        has_gt = np.isfinite(gt) & (gt > 0)
        inputs = fusion_inputs(result.graph, k, settings_from(cfg["fusion"], FusionSettings, "fusion"),
                               cfg["tracking"]["stride"], dataset.camera,
                               prior, dataset[kf.frame], stability=True)
        monos = {align: aligned_prior(inputs, align) for align in {a for _, _, a in rows.values()}}
        configured = inputs.stability if cfg["fusion"]["mono_stability"] else None
        fused = {name: fuse_counted(mode, inputs.mv_depth, monos[align], inputs.count, inputs.n_key, weights=weights,
                                    stability=configured)
                 for name, (mode, weights, align) in rows.items()}
        other = "confidence_unstable" if cfg["fusion"]["mono_stability"] else "confidence_stable"
        fused[other] = fuse_counted("confidence", inputs.mv_depth, monos[cfg["fusion"]["prior_align"]], inputs.count,
                                    inputs.n_key, weights=cfg["fusion"]["weights"],
                                    stability=None if cfg["fusion"]["mono_stability"] else inputs.stability)
        mv_mask = has_gt & (fused["mv"].depth > 0)
        if scale is None and not mv_mask.any():
            continue   # no multi-view pixel to take this keyframe's scale from
        kf_scale = scale if scale is not None else float(np.median(gt[mv_mask] / fused["mv"].depth[mv_mask]))
        count, n_key = inputs.count, inputs.n_key
        splits = {"n0": count == 0, "partial": (count > 0) & (count < n_key), "full": (count == n_key) & (n_key > 0)}
        totals["gt"] += int(has_gt.sum())
        for s in SPLITS:
            totals[s] += int((has_gt & splits[s]).sum())
        for mode, f in fused.items():
            covered = has_gt & (f.depth > 0)
            error = np.abs(kf_scale * f.depth.astype(np.float64) - gt)
            acc.add(mode, "all", error, covered)
            acc.add(mode, "gt", np.zeros_like(error), has_gt)
            for s in SPLITS:
                acc.add(mode, s, error, covered & splits[s])
            acc.add(mode, "mv_pixels", error, covered & mv_mask)
    return acc, totals


def table(acc: Accumulator, totals: dict) -> tuple[list[str], dict]:
    summary = {}
    for mode in dict.fromkeys(m for m, _ in acc.num):
        summary[mode] = {
            "proxy_depth_l1_m": acc.mean(mode, "all"),
            "coverage": acc.num.get((mode, "all"), 0) / max(totals["gt"], 1),
            **{f"l1_{s}_m": acc.mean(mode, s) for s in SPLITS},
            "l1_on_mv_pixels_m": acc.mean(mode, "mv_pixels"),
        }
    def fmt(v):
        return "-" if v is None else f"{v:.4f}"
    share = " ".join(f"{s}={totals[s] / max(totals['gt'], 1):.1%}" for s in SPLITS)
    lines = [f"pixels with GT: {totals['gt']}  ({share})",
             "mode                     | L1 all (m) | coverage | L1 n=0  | L1 0<n<N | L1 n=N  | L1 on mv pixels"]
    for mode, row in summary.items():
        lines.append(f"{mode:<24} | {fmt(row['proxy_depth_l1_m']):>10} | {row['coverage']:>8.1%} | "
                     f"{fmt(row['l1_n0_m']):>7} | {fmt(row['l1_partial_m']):>8} | {fmt(row['l1_full_m']):>7} | "
                     f"{fmt(row['l1_on_mv_pixels_m']):>8}")
    return lines, summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder with GT depth and poses")
    ap.add_argument("--config", default=None, help="dataset config (configs/*.yaml)")
    ap.add_argument("--cache", default=None, help="pickle of the tracking result (written if absent)")
    ap.add_argument("--slam", action="store_true",
                    help="track as `fgslam run --tracking-only` does (with loop closure and global BA)")
    ap.add_argument("--scale", choices=("trajectory", "keyframe"), default="trajectory",
                    help="to metres by the trajectory's Sim(3) scale (default) or per keyframe (diagnostic)")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    ap.add_argument("overrides", nargs="*", help="config key=value overrides")
    args = ap.parse_args(argv)

    cfg = load_config(args.config, args.overrides)
    # data.path from --data, beside cfg (whose data section keys the tracking cache, made without the path)
    dataset = dataset_from_config({**cfg, "data": {**cfg["data"], "path": args.data}})   # rectified as a run's
    cache = Path(args.cache) if args.cache else None
    # Beside a tracking cache, the prior's per-frame outputs are cached too (<cache>.priors/mono_priors).
    prior = prior_from_config(cfg, None if cache is None else cache.with_suffix(".priors"))
    result, runtime = tracked(dataset, cfg, prior, cache, slam=args.slam)
    scale = trajectory_scale(dataset, result)
    acc, totals = evaluate(dataset, cfg, result, prior, scale if args.scale == "trajectory" else None)
    lines, summary = table(acc, totals)
    print(f"{dataset.name}: {len(result.graph.keyframes)} keyframes, tracking {runtime:.0f} s "
          f"({'frontend + backend' if args.slam else 'frontend'}), "
          f"Sim(3) scale {scale:.4f}, prior {cfg['mono']['kind']}, neighbours {cfg['fusion']['neighbours']}, "
          f"weights {cfg['fusion']['weights']}, prior alignment {cfg['fusion']['prior_align']}, "
          f"L1 after the {args.scale} scale")
    print("\n".join(lines))
    if args.json:
        print(json.dumps({"modes": summary, "scale": scale, "scale_kind": args.scale,
                          "keyframes": len(result.graph.keyframes),
                          "pixel_shares": {s: totals[s] / max(totals["gt"], 1) for s in SPLITS}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
