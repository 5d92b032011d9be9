"""Rasterizer backends side by side: forward and forward+backward seconds per render.

Scene: N Gaussians spread through the view frustum at depths 2..5 (world units), sizes a few pixels at
256x192, opacities 0.3..0.95 -- a stand-in for a mapped room. Each time is the best of `--repeats` runs
(best, not median: the machine is shared) after one warm-up that pays numba's compile / cache load. Torch
cases predicted (from its measured cost per Gaussian-pixel evaluation) to exceed `--torch-limit` seconds
are skipped and marked so; those predicted over 5 s run once. Prints a table; with --json the last line
is {"cases": [...]}.

    .venv/bin/python -m bench.rasterizer [--json] [--repeats 3] [--torch-limit 60] [--threads N]

--threads sets both torch's and numba's thread count (default: numba's default, all cores); on a shared,
overloaded machine `--threads 1` gives the stabler per-core comparison.
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numba
import torch

from mapping.rasterize import available_backends, rasterize
from mapping.rasterize.projection import project_gaussians
from mapping.rasterize.tiling import bin_gaussians

GAUSSIANS = (5_000, 20_000, 100_000)
RESOLUTIONS = ((128, 96), (256, 192), (512, 384))


def make_scene(n: int, width: int, height: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    fx = fy = 0.9 * width
    intrinsics = (fx, fy, width / 2, height / 2)
    z = 2.0 + 3.0 * torch.rand(n, generator=g)
    u = (torch.rand(n, generator=g) * 1.1 - 0.05) * width
    v = (torch.rand(n, generator=g) * 1.1 - 0.05) * height
    means = torch.stack([(u - width / 2) * z / fx, (v - height / 2) * z / fy, z], dim=-1)
    scales = torch.exp(torch.empty(n, 3).uniform_(math.log(0.01), math.log(0.05), generator=g))
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    opacities = 0.3 + 0.65 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    params = [p.requires_grad_(True) for p in (means, quats, scales, opacities, colors)]
    return params, torch.eye(4), intrinsics


def evaluations(params, viewmat, intrinsics, width, height, tile_size=16) -> int:
    """Gaussian-pixel evaluations of the tile lists: what the torch reference's cost scales with."""
    with torch.no_grad():
        proj = project_gaussians(*params[:3], viewmat, intrinsics, width, height, 1e-3, 1e10)
        bins = bin_gaussians(proj.means2d.numpy(), proj.radii.numpy(), proj.depths.numpy(),
                             width, height, tile_size)
    return int(bins.gauss_ids.size) * tile_size * tile_size


def time_backend(backend, params, viewmat, intrinsics, width, height, repeats, warm_up=True):
    def render():
        return rasterize(*params, viewmat, intrinsics, width, height, backend=backend)

    def forward_backward():
        out = render()
        (out.color.sum() + 0.1 * out.depth.sum() + out.alpha.sum()).backward()

    if warm_up:
        forward_backward()                               # numba compile / cache load, CUDA init
    fwd, fwdbwd = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        render()
        fwd.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        forward_backward()
        fwdbwd.append(time.perf_counter() - t0)
    return min(fwd), min(fwdbwd)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print the cases as JSON on the last line")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--torch-limit", type=float, default=60.0,
                    help="skip torch cases predicted to take longer than this many seconds (fwd+bwd)")
    ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    ap.add_argument("--quick", action="store_true", help="only 20k Gaussians at 256x192 (the issue's target)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)

    backends = available_backends()
    torch_rate = None                                    # torch fwd+bwd seconds per evaluation
    cases, rows = [], []
    sizes = [(20_000, (256, 192))] if args.quick else [(n, res) for n in GAUSSIANS for res in RESOLUTIONS]
    for n, (width, height) in sizes:
        params, viewmat, intrinsics = make_scene(n, width, height)
        timings, note = {}, ""
        for backend in backends:
            if backend == "gsplat":
                params_dev = [p.detach().cuda().requires_grad_(True) for p in params]
                timings[backend] = time_backend(backend, params_dev, viewmat.cuda(), intrinsics,
                                                width, height, args.repeats)
                continue
            repeats, warm_up = args.repeats, True
            if backend == "torch":                       # nothing to warm up; long cases run once
                predicted = None if torch_rate is None else \
                    torch_rate * evaluations(params, viewmat, intrinsics, width, height)
                if predicted is not None and predicted > args.torch_limit:
                    note = f"torch skipped (predicted {predicted:.0f} s)"
                    continue
                repeats = 1 if predicted is None or predicted > 5.0 else args.repeats
                warm_up = False
            timings[backend] = time_backend(backend, params, viewmat, intrinsics, width, height,
                                            repeats, warm_up)
            if backend == "torch":
                rate = timings["torch"][1] / evaluations(params, viewmat, intrinsics, width, height)
                torch_rate = rate if torch_rate is None else max(torch_rate, rate)
        torch_fb = timings.get("torch", (None, None))[1]
        cpu_fb = timings["cpu"][1]
        speedup = torch_fb / cpu_fb if torch_fb is not None else None
        cases.append({"gaussians": n, "width": width, "height": height, "torch_fwdbwd_s": torch_fb,
                      "cpu_fwdbwd_s": cpu_fb, "speedup": speedup,
                      **({"gsplat_fwdbwd_s": timings["gsplat"][1]} if "gsplat" in timings else {})})
        rows.append((n, f"{width}x{height}", timings, speedup, note))

    def fmt(t):
        return "   skipped" if t is None else f"{t:10.4f}"
    header = f"{'gaussians':>9} {'size':>8} " + " ".join(
        f"{b + ' fwd':>10} {b + ' f+b':>10}" for b in backends) + f" {'cpu/torch':>9}"
    print(header)
    for n, size, timings, speedup, note in rows:
        cells = " ".join(f"{fmt(timings.get(b, (None,))[0])} {fmt(timings.get(b, (None, None))[1])}"
                         for b in backends)
        print(f"{n:>9} {size:>8} {cells} {f'{speedup:8.1f}x' if speedup else '        -'} {note}")
    print(f"(seconds, best of {args.repeats} runs after a warm-up; torch cases predicted over 5 s run once; "
          f"{args.threads} thread(s) for torch and numba)")
    if args.json:
        print(json.dumps({"cases": cases}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
