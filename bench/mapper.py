"""Mapping-only benchmark: the 3DGS mapper alone, on known keyframes, poses and depths.

Two sources of keyframes:
- the synthetic scene with GT poses and GT depth, every `--kf-every`-th frame a keyframe;
- `--run DIR`: a run directory of `fgslam run` (its keyframes, their final poses and saved proxy
  depths, its dataset): the mapping settings are compared on real data without re-running tracking
  (the run's backend updates and their deformation are not replayed).

Each keyframe is added, then optimised with the given budget; after the closing colour refinement,
PSNR/SSIM are measured on the keyframes (with their exposure, the Splat-SLAM protocol) and on every
5th non-keyframe (held-out views, no exposure: the MonoGS protocol). Prints a table; `--json` adds a
last JSON line.

    .venv/bin/python -m bench.mapper [--frames 100] [--size 160 120] [--kf-every 4] [--json]
    .venv/bin/python -m bench.mapper --run runs/tum-full [--set iters_per_keyframe=20]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from fgslam.config import load_config
from fgslam.data import dataset_from_config, open_dataset
from fgslam.data.synth import generate
from fgslam.eval.run import HELDOUT_EVERY
from fgslam.rundir import RunDir
from mapping.losses import psnr, ssim
from mapping.mapper import Mapper


def to_torch(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


@dataclass
class Views:
    """What the mapper sees: keyframes (frame index, T_wc, depth) and held-out views (frame index, T_wc)."""
    dataset: object
    keyframes: list
    held_out: list


def evaluate(mapper: Mapper, ds, views, kf_ids=None) -> tuple[float, float]:
    psnrs, ssims = [], []
    camera = ds.camera
    for n, (i, pose) in enumerate(views):
        out = mapper.render(pose, camera.intrinsics, camera.width, camera.height,
                            kf_id=None if kf_ids is None else kf_ids[n])
        target = to_torch(ds[int(i)].image)
        psnrs.append(psnr(out.color, target))
        ssims.append(float(ssim(out.color, target)))
    return float(np.mean(psnrs)), float(np.mean(ssims))


def synthetic_views(args, tmp: str) -> Views:
    data = args.data
    if data is None:
        data = generate(Path(tmp) / "synth", frames=args.frames, size=tuple(args.size))
    ds = open_dataset(data, kind="synthetic", frames=args.range)
    keyframes = [(i, ds[i].pose, ds[i].depth) for i in range(0, len(ds), args.kf_every)]
    held_out = [(i, ds[i].pose) for i in range(len(ds)) if i % args.kf_every][::HELDOUT_EVERY]
    return Views(ds, keyframes, held_out)


def run_views(run_dir: Path) -> Views:
    """The keyframes of a run that have a saved proxy depth, with their final poses."""
    run = RunDir(run_dir)
    info = run.read_run_info()
    ds = dataset_from_config(run.read_config())
    _, kf_poses = run.read_keyframes()
    _, poses = run.read_trajectory()
    kf_frames = info["keyframe_frames"]
    keyframes = []
    for k, frame in enumerate(kf_frames):
        path = run.proxy_depth_file(k)
        if path.exists():
            keyframes.append((frame, kf_poses[k], np.load(path).astype(np.float32)))
    last = keyframes[-1][0]
    kf_set = set(kf_frames)
    held_out = [(i, poses[i]) for i in range(last) if i not in kf_set][::HELDOUT_EVERY]
    return Views(ds, keyframes, held_out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="synthetic scene folder (default: generate one)")
    parser.add_argument("--run", type=Path, default=None, help="replay the keyframes of this run directory")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--size", type=int, nargs=2, default=[160, 120], metavar=("W", "H"))
    parser.add_argument("--kf-every", type=int, default=4)
    parser.add_argument("--range", default=None, metavar="A:B", help="use only these frames of the scene")
    parser.add_argument("--keyframes", type=int, default=None, help="replay only the first N keyframes")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="mapping config overrides, e.g. --set iters_per_keyframe=20")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        views = run_views(args.run) if args.run else synthetic_views(args, tmp)
        views.keyframes = views.keyframes[:args.keyframes]
        views.held_out = [(i, pose) for i, pose in views.held_out if i < views.keyframes[-1][0]]
        ds, camera = views.dataset, views.dataset.camera
        base = RunDir(args.run).read_config()["mapping"] if args.run else None
        overrides = [f"mapping.{kv}" for kv in args.set]
        section = load_config(None, overrides)["mapping"] if base is None else {**base, **_explicit(overrides)}
        mapper = Mapper(section, seed=0)

        start = time.perf_counter()
        for kf_id, (i, pose, depth) in enumerate(views.keyframes):
            seeded = mapper.add_keyframe(kf_id, to_torch(ds[i].image), torch.from_numpy(depth), pose,
                                         camera.intrinsics)
            loss = mapper.optimize()
            print(f"keyframe {kf_id:3d} (frame {i:4d}): loss {loss:.4f}, {seeded} seeded, "
                  f"{mapper.num_gaussians} Gaussians, {time.perf_counter() - start:.1f} s", file=sys.stderr)
        mapping_s = time.perf_counter() - start
        start = time.perf_counter()
        mapper.finalize()
        final_s = time.perf_counter() - start

        kf_views = [(i, pose) for i, pose, _ in views.keyframes]
        psnr_kf, ssim_kf = evaluate(mapper, ds, kf_views, list(range(len(kf_views))))
        psnr_ho, ssim_ho = evaluate(mapper, ds, views.held_out)

    n_kf = len(views.keyframes)
    result = {"source": str(args.run) if args.run else "synthetic", "frames": len(ds),
              "width": camera.width, "height": camera.height, "keyframes": n_kf,
              "held_out": len(views.held_out), "settings": args.set,
              "backend": mapper.config.backend, "gaussians": mapper.num_gaussians,
              "psnr_kf": psnr_kf, "ssim_kf": ssim_kf, "psnr_heldout": psnr_ho, "ssim_heldout": ssim_ho,
              "s_per_keyframe": mapping_s / n_kf, "finalize_s": final_s,
              "total_s": mapping_s + final_s}
    source = f"run {args.run} (final poses, saved proxy depths)" if args.run else "synthetic scene, GT poses + GT depth"
    print(f"mapping-only, {source}, {camera.width}x{camera.height}, backend {result['backend']}, "
          f"settings {' '.join(args.set) or 'default'}")
    print(f"{'views':<10} {'count':>6} {'PSNR dB':>8} {'SSIM':>6}")
    print(f"{'keyframes':<10} {n_kf:>6} {psnr_kf:>8.2f} {ssim_kf:>6.3f}")
    print(f"{'held-out':<10} {len(views.held_out):>6} {psnr_ho:>8.2f} {ssim_ho:>6.3f}")
    print(f"gaussians {mapper.num_gaussians}, {result['s_per_keyframe']:.2f} s per keyframe, "
          f"final refinement {final_s:.1f} s, total {result['total_s']:.1f} s")
    if args.json:
        print(json.dumps(result))


def _explicit(overrides: list[str]) -> dict:
    """The keys the user set on the command line (they win over the run's own settings)."""
    keys = {kv.split("=", 1)[0].split(".", 1)[1] for kv in overrides}
    return {k: v for k, v in load_config(None, overrides)["mapping"].items() if k in keys}


if __name__ == "__main__":
    main()
