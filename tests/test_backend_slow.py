"""End to end on `fgslam synth --loop`: the streaming loop users run (`fgslam run --tracking-only`) with
the backend against the same without it (slow: two tracking runs of 120 frames at 320x240, a few
minutes on two cores)."""
import numpy as np
import pytest

from fgslam.config import load_config
from fgslam.data import open_dataset
from fgslam.data.synth import generate
from fgslam.eval.trajectory import ate
from fgslam.session import stream

FRAMES = 120
TRACKING_ONLY = ["data.size=[320, 240]", "mapping.enabled=false", "viz.rerun=off"]


@pytest.fixture(scope="module")
def loop_runs(tmp_path_factory):
    path = generate(tmp_path_factory.mktemp("loop"), frames=FRAMES, size=(320, 240), loop=True, seed=0)
    cfg = load_config(None, TRACKING_ONLY)
    dataset = open_dataset(path, size=cfg["data"]["size"])
    gt = (dataset.timestamps, dataset.gt_poses())
    alone = stream(load_config(None, TRACKING_ONLY + ["backend.loop=false", "backend.global_ba=false"]), dataset)
    session = stream(cfg, dataset)
    ate_alone = ate((alone.result.timestamps, alone.result.poses), gt)["ate_rmse_m"]
    ate_backend = ate((session.result.timestamps, session.result.poses), gt)["ate_rmse_m"]
    print(f"ATE tracker alone {ate_alone:.4f} m, with backend {ate_backend:.4f} m; {session.backend.metrics()}")
    return alone, session, ate_alone, ate_backend


@pytest.mark.slow
def test_loop_closure_closes_the_synthetic_loop_and_lowers_ate(loop_runs):
    alone, session, ate_alone, ate_backend = loop_runs
    result, backend = session.result, session.backend
    assert alone.backend is None
    frames = result.keyframe_indices
    revisits = [(i, j) for i, j in backend.loop_pairs if frames[i] > 0.75 * FRAMES and frames[j] < 0.25 * FRAMES]
    assert revisits, f"no loop at the revisit: {backend.loop_pairs}"
    assert session.last_update.kind == "final" and backend.counters.ba_runs >= 2
    assert ate_backend <= 0.85 * ate_alone
    assert np.isfinite(result.poses).all()


@pytest.mark.slow
def test_loop_closure_on_the_synthetic_loop_cuts_ate_by_a_fifth(loop_runs):
    """Measured at 2026-12-22 (commit 6f476fa): 4.76 -> 3.61 mm, 24%. At e90ee4f it was 5.5 -> 3.6 mm (35%): measuring
    each edge pair once (30b9d30) made the frontend alone better, the backend's result stayed."""
    _, _, ate_alone, ate_backend = loop_runs
    assert ate_backend <= 0.8 * ate_alone
