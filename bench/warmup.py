"""Is the frontend's warm-up robust? Tracking only on the synthetic room under 20 seeded perturbations: additive
Gaussian image noise, a later first frame, every 2nd / 3rd frame, and combinations. Per run: frames, keyframes,
the frames of the warm-up keyframes and the Sim(3)-aligned ATE; at the end the median and worst ATE and their
ratio (worst at most 2x the median is the aim).

    .venv/bin/python -m bench.warmup [--data DIR] [--config configs/synthetic.yaml] [--only NAME,...] [--json]
                                     [key=value ...]

Without `--data` the scene is rendered first (`fgslam synth`: 120 frames, 320x240, seed 0) into a temporary
folder. Each run is what `fgslam run --config configs/synthetic.yaml --tracking-only --frames A:B:S` does
(mapping off, backend on; `fgslam.session.stream`), on frames wrapped in `fgslam.data.noisy.NoisyDataset`.
Noise sigma is in grey levels of 255, seeded per frame. `--json` prints one JSON object as the last line.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass

import numpy as np

from fgslam.config import load_config
from fgslam.data import dataset_from_config
from fgslam.data.noisy import NoisyDataset
from fgslam.data.synth import generate
from fgslam.eval.trajectory import ate
from fgslam.pipeline import resolve_config, seed_everything
from fgslam.session import stream


@dataclass(frozen=True)
class Perturbation:
    """Image noise of `sigma` grey levels (seed `seed`), the first frame `start`, every `step`-th frame."""

    sigma: float = 0.0
    start: int = 0
    step: int = 1
    seed: int = 0

    @property
    def name(self) -> str:
        parts = ([f"noise {self.sigma:g}" + (f" seed {self.seed}" if self.seed else "")] if self.sigma else [])
        parts += [f"start {self.start}"] if self.start else []
        parts += [f"every {self.step}"] if self.step > 1 else []
        return " + ".join(parts) or "none"

    @property
    def frames(self) -> str | None:
        """The `data.frames` selection (None: every frame)."""
        return None if self.start == 0 and self.step == 1 else f"{self.start}::{self.step}"


PERTURBATIONS = (
    Perturbation(),
    *(Perturbation(sigma=s) for s in (1, 2, 4, 8)),
    Perturbation(sigma=2, seed=1),
    *(Perturbation(start=k) for k in (3, 7, 15, 30)),
    *(Perturbation(step=s) for s in (2, 3)),
    Perturbation(start=5, step=2),
    Perturbation(start=11, step=3),
    Perturbation(sigma=2, start=7),
    Perturbation(sigma=8, start=3),
    Perturbation(sigma=2, step=2),
    Perturbation(sigma=4, step=3),
    Perturbation(sigma=2, start=7, step=2),
    Perturbation(sigma=4, start=13, step=3),
)


def run_perturbed(config: str, data: str, perturbation: Perturbation, overrides) -> dict:
    """One tracking-only run of `data` under `perturbation`: its row of the table."""
    frames = [f"data.frames='{perturbation.frames}'"] if perturbation.frames else []
    cfg = resolve_config(load_config(config, [*overrides, f"data.path={data}", *frames]), tracking_only=True)
    seed_everything(cfg["seed"])
    dataset = NoisyDataset(dataset_from_config(cfg), perturbation.sigma / 255.0, perturbation.seed)
    result = stream(cfg, dataset).result
    stats = ate((result.timestamps, result.poses), (np.asarray(dataset.timestamps), dataset.gt_poses()), align="sim3")
    warmup = result.keyframe_indices[: cfg["tracking"]["warmup"]]
    return {"perturbation": perturbation.name, "frames": len(result.timestamps),
            "keyframes": len(result.keyframe_indices), "warmup_keyframe_frames": warmup.tolist(),
            "ate_cm": 100 * stats["ate_rmse_m"], "scale": stats["scale"], "rejected": result.rejected}


def summary(rows: list[dict]) -> dict:
    errors = np.array([r["ate_cm"] for r in rows])
    median, worst = float(np.median(errors)), float(errors.max())
    return {"median_ate_cm": median, "worst_ate_cm": worst, "worst_over_median": worst / median,
            "worst": rows[int(errors.argmax())]["perturbation"]}


def table(rows: list[dict]) -> str:
    head = ["perturbation", "frames", "keyframes", "warm-up keyframes (selected frame)", "ATE (cm)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += [f"| {r['perturbation']} | {r['frames']} | {r['keyframes']} | "
              f"{' '.join(str(f) for f in r['warmup_keyframe_frames'])} | {r['ate_cm']:.2f} |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=None, help="the synthetic scene (default: render it)")
    parser.add_argument("--config", default="configs/synthetic.yaml")
    parser.add_argument("--only", default=None, help="comma-separated perturbation names (default: all 20)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    chosen = [p for p in PERTURBATIONS if args.only is None or p.name in args.only.split(",")]
    data = args.data or str(generate(tempfile.mkdtemp(prefix="warmup-scene-")))
    rows = []
    for perturbation in chosen:
        rows.append(run_perturbed(args.config, data, perturbation, args.overrides))
        print(f"{rows[-1]['perturbation']}: {rows[-1]['keyframes']} keyframes, ATE {rows[-1]['ate_cm']:.2f} cm",
              flush=True)
    s = summary(rows)
    print(table(rows))
    print(f"\nmedian ATE {s['median_ate_cm']:.2f} cm, worst {s['worst_ate_cm']:.2f} cm ({s['worst']}), "
          f"worst/median {s['worst_over_median']:.2f}")
    if args.json:
        print(json.dumps({"data": data, "config": args.config, "overrides": args.overrides, "rows": rows, **s}))


if __name__ == "__main__":
    main()
