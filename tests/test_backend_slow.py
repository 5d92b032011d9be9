"""End to end on `fgslam synth --loop`: tracker + backend against the tracker alone (slow: two tracking
runs of 120 frames at 320x240, a few minutes on two cores)."""
import numpy as np
import pytest

from fgslam.backend import track_with_backend
from fgslam.config import load_config
from fgslam.data import open_dataset
from fgslam.eval.trajectory import ate
from fgslam.flow import make_flow_from_config
from fgslam.synth import generate
from fgslam.tracking import run_tracking

FRAMES = 120


@pytest.mark.slow
def test_loop_closure_on_the_synthetic_loop_cuts_ate_by_30_percent(tmp_path):
    path = generate(tmp_path / "loop", frames=FRAMES, size=(320, 240), loop=True, seed=0)
    cfg = load_config(None, ["data.size=[320, 240]"])
    dataset = open_dataset(path, size=cfg["data"]["size"])
    gt = (dataset.timestamps, dataset.gt_poses())

    alone = run_tracking(dataset, cfg["tracking"], progress=False)
    result, backend, updates = track_with_backend(dataset, cfg, make_flow_from_config(cfg["tracking"]))
    ate_alone = ate((alone.timestamps, alone.poses), gt)["ate_rmse_m"]
    ate_backend = ate((result.timestamps, result.poses), gt)["ate_rmse_m"]
    print(f"ATE tracker alone {ate_alone:.4f} m, with backend {ate_backend:.4f} m; {backend.metrics()}")

    frames = result.keyframe_indices
    revisits = [(i, j) for i, j in backend.loop_pairs if frames[i] > 0.75 * FRAMES and frames[j] < 0.25 * FRAMES]
    assert revisits, f"no loop at the revisit: {backend.loop_pairs}"
    assert updates[-1].kind == "final" and backend.counters.ba_runs >= 2
    assert ate_backend <= 0.7 * ate_alone
    assert np.isfinite(result.poses).all()
