"""The Gaussian map stays aligned through the backend's updates on `fgslam synth --loop` (slow: a whole
Session, tracking + backend + mapping of 120 frames at 320x240: ~6.5 min on two shared CPU cores).

The Session's `on_backend` observer renders every mapped keyframe at its current pose, with its exposure,
right before and right after each backend update that moves mapped keyframes (the loop closures, the
scheduled global BAs and the final one): the mean keyframe PSNR may not drop by more than 0.5 dB at any.
"""
import numpy as np
import pytest

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data import dataset_from_config
from fgslam.data.synth import generate
from fgslam.pipeline import seed_everything
from fgslam.session import Session
from mapping.losses import psnr

FRAMES = 120
# A smaller mapping budget than the demo's keeps the test's runtime down; tracking and backend are as
# configured, and the loop must still close at the revisit (asserted below).
OVERRIDES = ["mapping.iters_per_keyframe=15", "mapping.final_iters=1", "viz.rerun=off", "pipeline.mode=sequential"]


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a[:3, :3] @ b[:3, :3].T) - 1.0) / 2.0, -1.0, 1.0))))


def _mean_keyframe_psnr(mapper) -> float:
    return float(np.mean([psnr(mapper.render(kf.T_wc, kf.intrinsics, *kf.size, kf_id=k).color, kf.image)
                          for k, kf in mapper.keyframes.items()]))


@pytest.mark.slow
def test_keyframe_psnr_survives_every_backend_update_on_the_synthetic_loop(tmp_path):
    path = generate(tmp_path / "loop", frames=FRAMES, size=(320, 240), loop=True, seed=0)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={path}", f"out={tmp_path / 'run'}", *OVERRIDES])
    seed_everything(cfg["seed"])
    rows, before = [], {}

    def observe(event):
        value, keyframes = _mean_keyframe_psnr(session.mapper), session.mapper.keyframes
        if event.stage == "before":
            before.update(psnr=value, poses={k: kf.T_wc.copy() for k, kf in keyframes.items()})
            return
        turn = max(_turn_deg(keyframes[k].T_wc, T) for k, T in before["poses"].items())
        rows.append(dict(kind=event.update.kind, kfs=len(keyframes), loops=event.update.loops, turn=turn,
                         before=before["psnr"], after=value, refitted=len(event.refitted),
                         refit_steps=len(event.refitted) * cfg["backend"]["refit_steps"], seconds=event.map_seconds))

    (tmp_path / "run").mkdir()
    session = Session(cfg, dataset_from_config(cfg), tmp_path / "run", progress=False, on_backend=observe)
    session.process_frames()
    session.finish()

    print(f"\n{'kind':<10} {'mapped kf':>9} {'PSNR before':>11} {'after':>7} {'change':>7} {'refit kf':>8} "
          f"{'steps':>5} {'map s':>6} {'max turn':>8}  loops")
    for r in rows:
        print(f"{r['kind']:<10} {r['kfs']:>9} {r['before']:>11.2f} {r['after']:>7.2f} "
              f"{r['after'] - r['before']:>+7.2f} "
              f"{r['refitted']:>8} {r['refit_steps']:>5} {r['seconds']:>6.1f} {r['turn']:>8.3f}  {r['loops']}")
    frames = [kf.frame for kf in session.tracker.graph.keyframes]
    revisits = [(i, j) for i, j in session.backend.loop_pairs
                if frames[i] > 0.75 * FRAMES and frames[j] < 0.25 * FRAMES]
    assert revisits, f"no loop at the revisit: {session.backend.loop_pairs}"
    assert rows and rows[-1]["kind"] == "final"
    assert any(r["loops"] for r in rows), "no loop-closing update reached the mapped keyframes"
    worst = min(rows, key=lambda r: r["after"] - r["before"])
    assert worst["after"] >= worst["before"] - 0.5, worst
