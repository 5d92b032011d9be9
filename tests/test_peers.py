"""bench/peers.py: scoring, formatting and the static-baseline row (no COLMAP or tracking run here)."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgslam.data import synth
from fgslam.eval.trajectory import static_baseline

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_peers", REPO / "bench" / "peers.py")
peers = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = peers  # dataclasses look their module up there
_spec.loader.exec_module(peers)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return synth.generate(tmp_path_factory.mktemp("peers") / "scene", frames=12, size=(64, 48), seed=2)


def _gt(frames=30):
    poses = synth.camera_path(frames)
    return np.arange(frames) / 30.0, poses


def _sim3(poses, scale, rotation, translation):
    out = poses.copy()
    out[:, :3, :3] = rotation @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ rotation.T + translation
    return out


def test_score_aligns_by_sim3_on_the_posed_frames_only():
    stamps, poses = _gt()
    posed = np.arange(0, 30, 3)  # a method that registered every third frame, in its own world and scale
    rotation = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    estimate = peers.Estimate(stamps[posed], _sim3(poses[posed], 0.37, rotation, np.array([1.0, -2.0, 0.5])))
    row = peers.score("m", estimate, (stamps, poses), 30, 1.5, 100.0, max_diff=0.02)
    assert (row.registered, row.frames) == (10, 30)
    assert row.ate_rmse_m < 1e-9 and row.are_rmse_deg < 1e-6
    assert row.ate_static_m == pytest.approx(static_baseline(poses[posed, :3, 3]))
    assert row.ate_static_m != pytest.approx(static_baseline(poses[:, :3, 3]))  # the floor on its own frames


def test_score_reports_a_perturbed_estimate_and_too_few_poses():
    stamps, poses = _gt()
    noisy = poses.copy()
    noisy[:, :3, 3] += np.random.default_rng(0).normal(scale=0.01, size=(30, 3))
    row = peers.score("noisy", peers.Estimate(stamps, noisy), (stamps, poses), 30, None, None, 0.02)
    assert 0.003 < row.ate_rmse_m < 0.02
    few = peers.score("few", peers.Estimate(stamps[:2], poses[:2]), (stamps, poses), 30, 1.0, 1.0, 0.02)
    assert few.registered == 2 and few.ate_rmse_m is None and "needs >= 3 poses" in few.note
    none = peers.score("none", None, (stamps, poses), 30, None, None, 0.02, note="skipped: no weights")
    assert none.registered == 0 and none.note == "skipped: no weights"


def test_table_and_json_formatting():
    rows = [peers.Row("a", 5, 10, 0.0123, 1.5, 2.25, 300.4, 0.05, ""),
            peers.Row("b", 0, 10, None, None, None, None, None, "skipped: why")]
    table = peers.format_table(rows).splitlines()
    assert len(table) == 4 and table[0].startswith("| method |")
    assert table[2] == "| a | 5 / 10 | 1.23 | 5.00 | 1.50 | 2.2 | 300 |  |"
    assert table[3] == "| b | 0 / 10 | - | - | - | - | - | skipped: why |"
    decoded = json.loads(peers.json_line(rows))["rows"]
    assert list(decoded[0])[:7] == list(peers.JSON_KEYS)
    assert decoded[1]["ate_rmse_m"] is None and decoded[0]["peak_mb"] == 300.4


def test_cam_from_world_inverts_to_camera_to_world():
    rotation = Rotation.from_rotvec([0.1, 0.7, -0.4]).as_matrix()
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, [0.5, -1.0, 2.0]
    cam_from_world = np.linalg.inv(pose)[:3]
    assert np.allclose(peers.cam_from_world_to_T_wc(cam_from_world), pose)


def test_colmap_rigid_matrix_convention():
    pycolmap = pytest.importorskip("pycolmap")
    quat = Rotation.from_rotvec([0.2, -0.3, 0.1]).as_quat()  # x y z w, pycolmap's order
    rigid = pycolmap.Rigid3d(pycolmap.Rotation3d(quat), np.array([0.3, 0.1, -0.2]))
    T_wc = peers.cam_from_world_to_T_wc(rigid.matrix())
    assert np.allclose(T_wc[:3, 3], rigid.inverse().translation)  # camera centre in world coordinates


def test_forward_init_names_colmap_mapper_options():
    pycolmap = pytest.importorskip("pycolmap")
    mapper = pycolmap.IncrementalPipelineOptions().mapper
    for name, value in peers.FORWARD_INIT.items():
        assert hasattr(mapper, name) and getattr(mapper, name) != value   # a real change from COLMAP's default


def test_self_calibrating_colmap_refines_its_intrinsics_and_the_fixed_one_does_not():
    pycolmap = pytest.importorskip("pycolmap")
    fixed, selfcal = (peers.colmap_options(pycolmap, flag, 0, {}) for flag in (False, True))
    for options, on in ((fixed, False), (selfcal, True)):
        assert options.ba_refine_focal_length is on and options.ba_refine_extra_params is on
        assert options.mapper.abs_pose_refine_focal_length is on and not options.ba_refine_principal_point
    assert peers.colmap_options(pycolmap, True, 0, peers.FORWARD_INIT).mapper.init_min_tri_angle == 4.0


def test_selected_methods():
    assert "fgslam-full" not in peers.selected_methods(None, full=False)
    assert peers.selected_methods(None, full=True)[-2:] == ["fgslam-full", "colmap"]
    assert peers.selected_methods("static, colmap", full=False) == ["static", "colmap"]
    assert "colmap-selfcal" not in peers.selected_methods(None, full=True, kind="folder")
    assert peers.selected_methods("fgslam-slam,colmap-selfcal", full=False) == ["fgslam-slam", "colmap-selfcal"]
    assert peers.selected_methods(None, full=False, kind="folder")[-2:] == ["colmap", "colmap-forward"]
    with pytest.raises(SystemExit, match="unknown method"):
        peers.selected_methods("static,orbslam", full=False)


def test_static_row_runs_in_a_child_process(scene, capsys):
    rows = peers.main(["--data", str(scene), "--only", "static", "--json"])
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["method"] for r in last["rows"]] == ["static"]
    row = last["rows"][0]
    gt = synth.camera_path(12)
    assert row["registered"] == row["frames"] == 12
    assert row["ate_rmse_m"] == pytest.approx(static_baseline(gt[:, :3, 3]), rel=1e-6)
    assert row["ate_rmse_m"] == pytest.approx(row["ate_static_m"])
    assert row["peak_mb"] > 20 and 0 <= row["wall_s"] < 30
    assert rows[0].registered == 12


def test_a_method_over_max_wall_is_stopped_and_says_so(scene, capsys):
    rows = peers.main(["--data", str(scene), "--only", "static", "--max-wall", "0.05"])
    assert rows[0].registered == 0 and rows[0].ate_rmse_m is None and rows[0].wall_s is None
    assert rows[0].note == "stopped after 0 s (--max-wall)"
    assert "stopped after" in capsys.readouterr().out
