"""Flow backends on real frames: end-point error against GT flow and time per pair.

GT flow comes from the GT depth of the first frame and the GT poses of both (TUM fr1/rpy by
default, read through ``fgslam.data``, undistorted): pixel p with depth z maps to
``proj(T_wj^-1 T_wi z K^-1 p)``; pixels without depth, leaving the image or occluded in frame j
(its depth there disagrees by more than 5%) are not scored. The GT itself carries ~1-2 px of error
(depth/colour timing), so small EPEs are upper bounds.

"with init" hands each backend the geometry flow a tracker would predict: the GT flow, filled to
every pixel from the nearest valid one, plus a smooth random error of 8 px mean magnitude (DESIGN,
Tracking). Rows also give the median GT motion (= the EPE of zero flow) and the EPE of that
initial flow, for scale; ``conf_ok`` / ``conf_bad`` are the mean confidence on pixels with EPE
below / above 3 px.

    .venv/bin/python -m bench.flow [--data DIR] [--size W H] [--gaps 1 3 6] [--pairs 3]
                                   [--backends dis spynet raft] [--spynet-levels N] [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from fgslam.data import open_dataset
from fgslam.flow import make_flow
from fgslam.geometry import depth_to_points, pixel_grid, project, relative_pose, transform_points

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199"
INIT_ERROR_PX = 8.0
OCCLUSION_TOLERANCE = 0.05


def gt_flow(frame_i, frame_j, intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """GT flow i -> j (H, W, 2) and the mask of pixels where it is known."""
    depth_i, depth_j = frame_i.depth.astype(np.float64), frame_j.depth.astype(np.float64)
    h, w = depth_i.shape
    points_j = transform_points(relative_pose(frame_j.pose, frame_i.pose), depth_to_points(depth_i, intrinsics))
    target, z_j = project(points_j, intrinsics)
    flow = (target - pixel_grid(h, w)).astype(np.float32)
    u, v = np.rint(target[..., 0]), np.rint(target[..., 1])
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    seen = depth_j[np.clip(v, 0, h - 1).astype(int), np.clip(u, 0, w - 1).astype(int)]
    visible = (seen > 0) & (np.abs(seen - z_j) < OCCLUSION_TOLERANCE * z_j)
    return flow, (depth_i > 0) & (z_j > 0) & inside & visible


def predicted_flow(flow: np.ndarray, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A dense stand-in for the geometry-predicted flow: GT filled from the nearest valid pixel plus
    a smooth random field of INIT_ERROR_PX mean magnitude."""
    _, (rows, cols) = ndimage.distance_transform_edt(~valid, return_indices=True)
    dense = flow[rows, cols]
    h, w = valid.shape
    error = cv2.resize(rng.normal(size=(3, 4, 2)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    error *= INIT_ERROR_PX / np.linalg.norm(error, axis=-1).mean()
    return (dense + error).astype(np.float32)


def epe(flow: np.ndarray, reference: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return np.linalg.norm(flow - reference, axis=-1)[valid]


def make_backend(name: str, spynet_levels: int | None):
    if name == "spynet":
        return make_flow("spynet", levels=spynet_levels)
    return make_flow(name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--size", type=int, nargs=2, default=[640, 480], metavar=("W", "H"))
    parser.add_argument("--gaps", type=int, nargs="+", default=[1, 3, 6])
    parser.add_argument("--pairs", type=int, default=3, help="image pairs per gap, spread over the sequence")
    parser.add_argument("--backends", nargs="+", default=["dis", "spynet", "raft"])
    parser.add_argument("--spynet-levels", type=int, default=None)
    parser.add_argument("--json", action="store_true", help="print the rows as a last JSON line")
    args = parser.parse_args()

    ds = open_dataset(args.data, size=list(args.size))
    intrinsics = ds.camera.intrinsics
    backends, skipped = {}, {}
    for name in args.backends:
        try:
            backends[name] = make_backend(name, args.spynet_levels)
        except (FileNotFoundError, ImportError) as err:
            skipped[name] = str(err)

    rows = []
    for gap in args.gaps:
        starts = np.linspace(0, len(ds) - 1 - gap, args.pairs).astype(int)
        pairs = []
        for i in starts:
            a, b = ds[int(i)], ds[int(i) + gap]
            flow, valid = gt_flow(a, b, intrinsics)
            init = predicted_flow(flow, valid, np.random.default_rng(int(i) * 100 + gap))
            pairs.append((a.image, b.image, flow, valid, init))
        gt_motion = np.concatenate([np.linalg.norm(p[2], axis=-1)[p[3]] for p in pairs])
        init_err = np.concatenate([epe(p[4], p[2], p[3]) for p in pairs])
        for name, est in backends.items():
            for use_init in (False, True):
                errors, seconds, conf_good, conf_bad = [], [], [], []
                for img1, img2, flow, valid, init in pairs:
                    t0 = time.perf_counter()
                    res = est(img1, img2, init if use_init else None)
                    seconds.append(time.perf_counter() - t0)
                    err = np.linalg.norm(res.flow - flow, axis=-1)
                    errors.append(err[valid])
                    conf_good.append(res.confidence[valid & (err < 3)])
                    conf_bad.append(res.confidence[valid & (err >= 3)])
                errors = np.concatenate(errors)
                bad = np.concatenate(conf_bad)
                rows.append(dict(
                    backend=name, gap=gap, init=use_init, pairs=len(pairs),
                    gt_motion_px=float(np.median(gt_motion)),
                    init_epe_px=float(np.median(init_err)) if use_init else None,
                    median_epe_px=float(np.median(errors)), mean_epe_px=float(np.mean(errors)),
                    within_3px=float(np.mean(errors < 3)),
                    conf_ok=float(np.concatenate(conf_good).mean()) if errors.min() < 3 else None,
                    conf_wrong=float(bad.mean()) if bad.size else None,
                    seconds_per_pair=float(np.mean(seconds)),
                ))

    fmt = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
    print(f"{ds.name} at {args.size[0]}x{args.size[1]}, {args.pairs} pairs per gap, "
          f"median EPE over pixels with GT flow (px); init = GT + smooth {INIT_ERROR_PX:.0f} px error")
    header = ("backend", "gap", "init", "motion", "init_epe", "med_epe", "mean_epe", "<3px",
              "conf_ok", "conf_bad", "s/pair")
    print(" ".join(f"{h:>8}" for h in header))
    for r in rows:
        cells = (r["backend"], r["gap"], "yes" if r["init"] else "no", fmt(r["gt_motion_px"]),
                 fmt(r["init_epe_px"]), fmt(r["median_epe_px"]), fmt(r["mean_epe_px"]), fmt(r["within_3px"]),
                 fmt(r["conf_ok"]), fmt(r["conf_wrong"]), f"{r['seconds_per_pair']:.3f}")
        print(" ".join(f"{str(c):>8}" for c in cells))
    for name, reason in skipped.items():
        print(f"{name}: skipped ({reason})")
    if args.json:
        print(json.dumps(dict(rows=rows, skipped=skipped)))


if __name__ == "__main__":
    main()
