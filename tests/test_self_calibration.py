"""`data.intrinsics: auto` end to end: a synthetic camera whose focal length the run is not told."""
import json

import numpy as np
import pytest

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data import dataset_from_config
from fgslam.data.synth import generate
from fgslam.pipeline import run
from fgslam.tracking.self_calibration import write_intrinsics
from fgslam.tracking.tracker import is_forward_step

FOCAL = 0.6                 # of the width: a wider lens than the 0.8 x the larger side the estimate starts from


@pytest.fixture(scope="module")
def wide_scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("wide") / "scene", frames=40, size=(192, 144), seed=0, focal=FOCAL)


def _run(scene, out, *overrides):
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}", f"out={out}", "viz.rerun=off",
                                                       *overrides])
    return run(cfg, tracking_only=True, progress=False)


def test_auto_finds_the_focal_length_it_was_not_told_and_tracks_as_well_as_with_it(wide_scene, tmp_path):
    auto = _run(wide_scene, tmp_path / "auto", "data.intrinsics=auto")
    given = _run(wide_scene, tmp_path / "given")
    record = json.loads((auto / "run_info.json").read_text())["intrinsics"]
    assert record["source"] == "auto" and record["determined"] and record["uncertainty"] < 0.05
    # within 2.5% on this 24x18 grid (at 320x240 the same room is within 0.4%: docs/RESULTS.md)
    assert record["native"][0] == pytest.approx(FOCAL * 192, rel=0.025)
    assert record["start_native"][0] == pytest.approx(0.8 * 192)
    saved = load_config(auto / "config.yaml", [])          # evaluation and export reopen the dataset through it
    assert saved["data"]["intrinsics"] == pytest.approx(record["native"], abs=1e-3)
    assert dataset_from_config(saved).camera.fx == pytest.approx(record["native"][0], rel=1e-4)
    metrics = {name: json.loads((path / "metrics.json").read_text())
               for name, path in (("auto", auto), ("given", given))}
    assert metrics["auto"]["intrinsics"]["source"] == "auto"
    assert metrics["given"]["intrinsics"]["source"] == "given"
    assert metrics["auto"]["ate_rmse_m"] <= 1.1 * metrics["given"]["ate_rmse_m"] + 1e-3
    assert "Intrinsics estimated from the footage" in (auto / "report.md").read_text()


def test_a_given_focal_length_can_be_refined_from_the_footage(wide_scene, tmp_path):
    wrong = [0.9 * FOCAL * 192, 0.9 * FOCAL * 192, 95.5, 71.5]     # a calibration 10% short
    out = _run(wide_scene, tmp_path / "refined", f"data.intrinsics={wrong}", "tracking.refine_intrinsics=true")
    record = json.loads((out / "run_info.json").read_text())["intrinsics"]
    assert record["source"] == "refined" and record["start_native"][0] == pytest.approx(wrong[0])
    assert record["native"][0] == pytest.approx(FOCAL * 192, rel=0.025)


def test_written_intrinsics_keep_the_lens_distortion_they_were_refined_under(wide_scene):
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={wide_scene}", "data.distortion=[0.05,0,0,0,0]"])
    raw = dataset_from_config(cfg, rectify=False)
    refined = raw.with_native_camera(raw.native_camera.with_focal_scale(1.1))
    c = refined.native_camera
    write_intrinsics(cfg, {"native": [c.fx, c.fy, c.cx, c.cy]}, raw.distortion)
    reopened = dataset_from_config(cfg)          # as evaluation and export reopen it from config.yaml
    assert reopened.camera.intrinsics == pytest.approx(refined.camera.intrinsics, rel=1e-5)
    assert np.abs(reopened[5].image - refined[5].image).mean() < 1e-3
    undistorted = raw.with_native_camera(c)
    assert np.abs(dataset_from_config({**cfg, "data": {**cfg["data"], "distortion": None}})[5].image
                  - undistorted[5].image).mean() > 1e-3      # dropping the distortion would show


def test_a_step_along_the_optical_axis_is_forward_and_a_sideways_one_is_not():
    step = np.eye(4)
    step[:3, 3] = (0.3, 0.1, 0.95)
    assert is_forward_step(step)
    step[:3, 3] = (0.9, 0.0, 0.4)
    assert not is_forward_step(step)
    step[:3, 3] = (0.0, 0.2, -0.98)           # reversing is forward motion too
    assert is_forward_step(step)


def test_with_a_rolling_shutter_readout_the_estimate_is_refined_on_the_rectified_frames(wide_scene, tmp_path):
    out = _run(wide_scene, tmp_path / "readout", "data.intrinsics=auto", "data.rolling_shutter=0.002")
    record = json.loads((out / "run_info.json").read_text())["intrinsics"]
    assert record["source"] == "auto" and record["determined"]
    assert record["raw_frames"]["source"] == "auto"                       # the first pass, on the raw frames
    assert record["start_native"] == record["raw_frames"]["start_native"]  # the guess both passes started from
    assert record["native"][0] == pytest.approx(FOCAL * 192, rel=0.025)
