"""Per-frame cost records (`run_info.json`) and the tables `bench/scaling.py` builds from them."""
import json

import numpy as np
import pytest

from bench.scaling import flatness, prefix_row
from fgslam.config import CONFIG_DIR, load_config
from fgslam.data.synth import camera_path, generate
from fgslam.pipeline import run


def test_laps_run_the_loop_path_k_times():
    poses = camera_path(241, laps=3)
    np.testing.assert_allclose(poses[0], poses[80], atol=1e-12)     # 80 frames a lap
    np.testing.assert_allclose(poses[0], poses[240], atol=1e-12)
    np.testing.assert_allclose(poses[:81], camera_path(81, loop=True), atol=1e-12)
    with pytest.raises(ValueError, match="--laps 0"):
        camera_path(10, laps=0)


def test_a_run_records_every_frame(tmp_path):
    scene = generate(tmp_path / "scene", frames=14, size=(128, 96), seed=5)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", ["tracking.warmup=4", "backend.every=3", "viz.rerun=off",
                                                      f"data.path={scene}", f"out={tmp_path / 'run'}"])
    info = json.loads((run(cfg, tracking_only=True, progress=False) / "run_info.json").read_text())
    seconds = np.asarray(info["frame_seconds"])
    assert len(seconds) == 14 and np.all(seconds > 0) and seconds.sum() <= info["runtime_s"]
    assert info["frame_keyframes"][-1] == len(info["keyframe_frames"])
    assert np.all(np.diff(info["frame_keyframes"]) >= 0) and info["frame_gaussians"] == [0] * 14
    rss = np.asarray(info["frame_peak_rss_mb"])
    assert np.all(np.diff(rss) >= 0) and 0 < rss[-1] <= info["peak_rss_mb"] + 0.05    # the record rounds to 0.1
    stages = info["frame_stage_seconds"]
    assert {"loading", "tracking", "backend"} <= set(stages) and all(len(v) == 14 for v in stages.values())
    per_frame = np.sum([v for v in stages.values()], axis=0)
    assert np.all(per_frame <= seconds + 1e-3)               # stages are parts of the frame's time


def _info(seconds, rss):
    n = len(seconds)
    return {"frame_seconds": list(seconds), "frame_stage_seconds": {"tracking": list(seconds)},
            "frame_keyframes": list(range(1, n + 1)), "frame_gaussians": [0] * n, "frame_peak_rss_mb": list(rss),
            "runtime_s": float(np.sum(seconds)) + 5.0, "peak_rss_mb": float(rss[-1]), "metrics": {}}


def test_prefix_rows_and_flatness_from_a_record():
    seconds = np.r_[np.full(100, 1.0), np.full(100, 2.0), np.full(100, 3.0), np.full(100, 4.0)]
    rss = 100.0 + 0.25 * np.arange(400)
    info = _info(seconds, rss)
    row = prefix_row(info, 200, full=False)
    assert row["keyframes"] == 200 and row["loop_seconds"] == 300.0
    assert row["quarter_s_per_frame"] == [1.0, 1.0, 2.0, 2.0] and row["peak_rss_mb"] == rss[199]
    full = prefix_row(info, 400, full=True)
    assert full["finish_seconds"] == 5.0 and full["frames_per_s"] == pytest.approx(400 / 1000, abs=1e-3)
    f = flatness(info)
    assert f["last_over_second_quarter"] == 2.0 and f["rss_mb_per_frame_after_200"] == pytest.approx(0.25)
