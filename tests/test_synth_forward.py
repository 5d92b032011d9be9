"""Forward-motion synthetic paths: their geometry, and tracking along them within 1% of the path length."""
import numpy as np
import pytest

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data import open_dataset
from fgslam.data.synth_forward import forward_path, generate_forward
from fgslam.eval.trajectory import ate
from fgslam.session import stream


def test_forward_path_moves_speed_per_frame_looking_along_the_travel():
    poses = forward_path("street", 20, 0.5)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert np.allclose(steps, 0.5, rtol=0.01)
    travel = poses[-1, :3, 3] - poses[0, :3, 3]
    view = poses[:, :3, 2]                              # the camera's z axis in the world
    assert np.all(view @ (travel / np.linalg.norm(travel)) > np.cos(np.radians(4)))
    with pytest.raises(ValueError):
        forward_path("corridor", 5, 0.0)


def test_corridor_is_closed_and_the_street_has_sky_above_the_horizon_only(tmp_path):
    corridor = open_dataset(generate_forward(tmp_path / "c", "corridor", frames=2, size=(64, 48)), size=None)
    street = open_dataset(generate_forward(tmp_path / "s", "street", frames=2, size=(64, 48)), size=None)
    assert (corridor[1].depth > 0).all()
    sky = street[0].depth == 0
    assert 0.05 < sky.mean() < 0.5 and not sky[32:].any()   # open above the horizon (and down the road), not below
    assert np.allclose(np.diff(street.gt_poses()[:, 1, 3]), 0.5)


def _track(tmp_path, path, speed, frames, overrides=()):
    data = generate_forward(tmp_path / "scene", path, frames=frames, speed=speed, size=(320, 240))
    cfg = load_config(CONFIG_DIR / "forward.yaml", [f"data.path={data}", "viz.rerun=off", "mapping.enabled=false",
                                                    *overrides])
    dataset = open_dataset(data, size=None)
    result = stream(cfg, dataset).result
    gt = dataset.gt_poses()
    length = float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum())
    return result, ate((result.timestamps, result.poses), (dataset.timestamps, gt), align="sim3"), length


def test_slow_walk_down_the_corridor_tracks_within_one_percent_of_the_path(tmp_path):
    result, stats, length = _track(tmp_path, "corridor", 0.03, 60)
    assert result.poses.shape == (60, 4, 4) and np.isfinite(result.poses).all()
    assert stats["ate_rmse_m"] <= 0.01 * length, (stats, length)
    assert stats["are_orient_rmse_deg"] < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("speed", [0.1, 0.2])
def test_faster_walks_track_within_one_percent_of_the_path(tmp_path, speed):
    """0.2 m per frame: median flow about 7 px at 320 px wide, the KITTI snippet's 2% of the width."""
    _, stats, length = _track(tmp_path, "corridor", speed, 60)
    assert stats["ate_rmse_m"] <= 0.01 * length, (stats, length)


def test_the_backend_keeps_what_the_frontend_had_on_a_forward_walk(tmp_path):
    """No loop on a walk down the corridor: the BA has nothing the frontend's windows lacked, and must not
    bend the path (fgslam/backend/backend.py, min_gain)."""
    _, alone, _ = _track(tmp_path / "alone", "corridor", 0.1, 40, ["backend.loop=false", "backend.global_ba=false"])
    _, full, length = _track(tmp_path / "full", "corridor", 0.1, 40)
    assert alone["ate_rmse_m"] <= 0.01 * length, (alone, length)
    assert full["ate_rmse_m"] <= 1.05 * alone["ate_rmse_m"], (full, alone)
