"""Does the OpenMP wait policy matter? Mapping steps under OMP_WAIT_POLICY=ACTIVE (spin: the libgomp
default) and PASSIVE (fgslam's default, set in `fgslam/__init__.py`), each in a fresh process (the policy
is read when the OpenMP runtime loads), optionally next to a busy process on the other core (what the
tracking thread is to the mapping thread in `pipeline.mode: async`).

    .venv/bin/python -m bench.omp_wait [--gaussians 20000] [--steps 20] [--busy]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

STEP_LOOP = r"""
import json, sys, time
import torch
from mapping.rasterize import rasterize
n, steps = int(sys.argv[1]), int(sys.argv[2])
g = torch.Generator().manual_seed(0)
leaves = {
    "means": torch.cat([torch.rand(n, 2, generator=g) * 2 - 1, 2 + torch.rand(n, 1, generator=g)], 1),
    "quats": torch.randn(n, 4, generator=g), "scales": 0.01 + 0.02 * torch.rand(n, 3, generator=g),
    "opacities": 0.2 + 0.6 * torch.rand(n, generator=g), "colors": torch.rand(n, 3, generator=g)}
leaves = {k: v.requires_grad_(True) for k, v in leaves.items()}
def step():
    out = rasterize(*leaves.values(), torch.eye(4), (100.0, 100.0, 80.0, 60.0), 160, 120, backend="cpu")
    (out.color.square().sum() + out.depth.sum()).backward()
step()
start = time.perf_counter()
for _ in range(steps):
    step()
print(json.dumps({"ms_per_step": (time.perf_counter() - start) / steps * 1e3}))
"""

BUSY = "import time\nwhile True:\n    sum(i * i for i in range(10000))\n"


def measure(policy: str, gaussians: int, steps: int) -> float:
    env = dict(os.environ, OMP_WAIT_POLICY=policy)
    out = subprocess.run([sys.executable, "-c", STEP_LOOP, str(gaussians), str(steps)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["ms_per_step"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaussians", type=int, default=20000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--busy", action="store_true", help="a CPU-bound process runs beside the steps")
    args = parser.parse_args()
    busy = subprocess.Popen([sys.executable, "-c", BUSY]) if args.busy else None
    try:
        rows = {policy: measure(policy, args.gaussians, args.steps) for policy in ("ACTIVE", "PASSIVE")}
    finally:
        if busy is not None:
            busy.kill()
    print(f"rasterize forward + backward, {args.gaussians} Gaussians, 160x120, {args.steps} steps"
          f"{', beside a busy process' if args.busy else ''}")
    print(f"{'OMP_WAIT_POLICY':<16} {'ms/step':>8}")
    for policy, ms in rows.items():
        print(f"{policy:<16} {ms:>8.1f}")


if __name__ == "__main__":
    main()
