"""The map refinement: pose steps recover a known pose; `fgslam refine` writes a run directory of its own."""
from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
import torch
from conftest import mapper_config

from fgslam.cli import main
from fgslam.config import CONFIG_DIR, ConfigError, load_config
from fgslam.data.synth import generate
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.pipeline import run
from fgslam.refine import refine_run
from fgslam.rundir import RunDirError
from mapping.mapper import Mapper
from mapping.pose import corrected_pose, se3_exp
from mapping.refine import Refinement, RefineSettings, RefineView

WIDTH, HEIGHT = 64, 48
INTRINSICS = (60.0, 60.0, 31.5, 23.5)


def _pose(yaw_deg: float, x: float) -> np.ndarray:
    a = math.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    T[0, 3] = x
    return T


def _textured_wall_map(seed: int = 0) -> Mapper:
    """A mapper holding a wall of small, opaque, randomly coloured Gaussians 2 m in front of the cameras."""
    g = torch.Generator().manual_seed(seed)
    mapper = Mapper(mapper_config(exposure=True))
    n = 1500
    means = torch.cat([torch.rand(n, 2, generator=g) * torch.tensor([3.0, 2.4]) - torch.tensor([1.5, 1.2]),
                       2.0 + 0.3 * torch.rand(n, 1, generator=g)], dim=1)
    params = mapper.model.new_tensors(means=means, log_scales=torch.full((n, 3), math.log(0.03)),
                                      quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
                                      opacity_logits=torch.full((n,), 3.0),
                                      sh_dc=torch.randn(n, 3, generator=g) * 1.5)
    mapper.model.replace(params, torch.zeros(n, dtype=torch.int64))
    mapper.scene_scale = 2.0
    for k in range(3):
        mapper.exposures.add(k, trainable=False)
    return mapper


def _rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return math.degrees(math.acos(np.clip(cos, -1.0, 1.0)))


def test_pose_steps_recover_a_perturbed_camera():
    """Views rendered from the true map at true poses; two of three cameras start off by about 1 degree and
    2 cm. Map and poses refined together, the first view holding the gauge: the cameras return to the truth."""
    mapper = _textured_wall_map()
    truth = [_pose(0, 0.0), _pose(4, 0.15), _pose(-3, -0.1)]
    images = [mapper.render(T, INTRINSICS, WIDTH, HEIGHT).color for T in truth]
    offsets = [None, torch.tensor([0.012, -0.01, 0.008, 0.02, -0.015, 0.01]),
               torch.tensor([-0.01, 0.014, -0.006, -0.015, 0.02, -0.01])]
    start = [T if d is None else corrected_pose(T, d.double()) for T, d in zip(truth, offsets)]
    views = [RefineView(k, images[k], start[k], INTRINSICS) for k in range(3)]
    refinement = Refinement(mapper, views, RefineSettings(iterations=240, refine_poses=True, lr_pose=3e-3))
    report = refinement.run()
    poses = refinement.poses()
    assert report.steps == 240 and not report.stopped_by_budget
    np.testing.assert_array_equal(poses[0], truth[0])               # the gauge view does not move
    for k in (1, 2):
        before_rot, after_rot = _rotation_error_deg(start[k], truth[k]), _rotation_error_deg(poses[k], truth[k])
        before_t = np.linalg.norm(start[k][:3, 3] - truth[k][:3, 3])
        after_t = np.linalg.norm(poses[k][:3, 3] - truth[k][:3, 3])
        assert before_rot > 0.8 and after_rot < 0.25 * before_rot, (k, before_rot, after_rot)
        assert after_t < 0.25 * before_t, (k, before_t, after_t)


def test_fixed_poses_stay_and_the_time_budget_ends_the_steps():
    mapper = _textured_wall_map()
    T = _pose(2, 0.05)
    image = mapper.render(T, INTRINSICS, WIDTH, HEIGHT).color
    views = [RefineView(0, image, _pose(0, 0.0), INTRINSICS), RefineView(1, image, T, INTRINSICS)]
    refinement = Refinement(mapper, views, RefineSettings(iterations=10 ** 6, budget_s=0.5))
    report = refinement.run()
    assert report.stopped_by_budget and 0 < report.steps < 10 ** 6
    np.testing.assert_array_equal(refinement.poses()[1], T)


def test_refine_settings_are_checked():
    mapper = _textured_wall_map()
    view = RefineView(0, torch.zeros(3, HEIGHT, WIDTH), np.eye(4), INTRINSICS)
    with pytest.raises(ValueError, match="budget_s"):
        Refinement(mapper, [view], RefineSettings(iterations=1, budget_s=0.0))
    with pytest.raises(ValueError, match="no views"):
        Refinement(mapper, [], RefineSettings(iterations=1))
    with pytest.raises(KeyError, match="no exposure for view 7"):
        Refinement(mapper, [view, RefineView(7, view.image, np.eye(4), INTRINSICS)], RefineSettings(iterations=1))


def test_a_twist_acts_on_the_camera_side():
    xi = torch.tensor([0.1, -0.2, 0.05, 0.3, 0.1, -0.2], dtype=torch.float64)
    T = _pose(10, 0.5)
    np.testing.assert_allclose(np.linalg.inv(corrected_pose(T, xi)), se3_exp(xi).numpy() @ np.linalg.inv(T),
                               atol=1e-12)
    np.testing.assert_allclose(se3_exp(torch.zeros(6, dtype=torch.float64)).numpy(), np.eye(4))


# ------------------------------------------------------------------------------------------ the runner
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A run mapped at half the footage's resolution (96x72 of 192x144)."""
    root = tmp_path_factory.mktemp("refine")
    scene = generate(root / "scene", frames=24, size=(192, 144), seed=1, progress=False)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [
        "mapping.iters_per_keyframe=8", "mapping.final_iters=20", "tracking.warmup=4", "backend.every=3",
        "data.size=[96,72]", "viz.rerun=off", f"data.path={scene}", f"out={root / 'run'}"])
    return run(cfg, progress=False)


def _digests(folder) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_refine_writes_a_run_directory_beside_the_run(small_run):
    before = _digests(small_run)
    out = refine_run(small_run, progress=False, iterations_per_view=4)
    assert out == small_run / "refined"
    assert _digests(small_run) == before                                  # the run's own files are untouched
    metrics = json.loads((out / "metrics.json").read_text())
    record = json.loads((out / "refine.json").read_text())
    assert record["resolution"] == [192, 144] and record["run_map"]["resolution"] == [96, 72]
    assert record["steps"] == 4 * record["views"] and record["views"] == len(json.loads(
        (small_run / "run_info.json").read_text())["keyframe_frames"])
    for key in ("psnr_kf_upsampled", "psnr_heldout_upsampled", "psnr_kf_rendered_at_this_resolution"):
        assert math.isfinite(record["run_map"][key])
    assert math.isfinite(metrics["psnr_kf"]) and math.isfinite(metrics["psnr_heldout"])
    assert math.isfinite(metrics["ate_rmse_m"])
    assert metrics["null_reasons"]["proxy_depth_l1_m"].startswith("no proxy_depth/")
    assert sorted((out / "renders").glob("kf_*_render.png"))
    ts_run, _ = read_tum_trajectory(small_run / "trajectory.txt")
    ts_refined, poses = read_tum_trajectory(out / "trajectory.txt")
    np.testing.assert_array_equal(ts_run, ts_refined)
    kf_after = read_tum_trajectory(out / "keyframes.txt")[1]
    kf_before = read_tum_trajectory(small_run / "keyframes.txt")[1]
    run_poses = read_tum_trajectory(small_run / "trajectory.txt")[1]
    kf_frames = json.loads((small_run / "run_info.json").read_text())["keyframe_frames"]
    assert not np.allclose(kf_after[1:], kf_before[1:], atol=1e-6)      # the poses were refined ...
    np.testing.assert_array_equal(kf_after[0], kf_before[0])             # ... but the gauge keyframe's
    for k, f in enumerate(kf_frames):                                    # a keyframe's frame moves with it
        np.testing.assert_allclose(poses[f] @ np.linalg.inv(run_poses[f]), kf_after[k] @ np.linalg.inv(kf_before[k]),
                                   atol=1e-6)
    cfg = load_config(out / "config.yaml")
    assert cfg["data"]["size"] is None and cfg["refine"]["iterations_per_view"] == 4
    assert main(["eval", str(out), "-q"]) == 0                            # a run directory like any other
    with pytest.raises(RunDirError, match="holds another run"):
        refine_run(small_run, progress=False)


def test_refine_from_the_command_line_with_every_frame_and_fixed_poses(small_run, tmp_path):
    out = tmp_path / "refined_all"
    assert main(["refine", str(small_run), "--out", str(out), "--views", "all", "--poses", "fixed",
                 "--iterations", "12", "-q"]) == 0
    record = json.loads((out / "refine.json").read_text())
    info = json.loads((small_run / "run_info.json").read_text())
    assert record["views"] > len(info["keyframe_frames"]) and record["steps"] == 12
    np.testing.assert_allclose(read_tum_trajectory(out / "trajectory.txt")[1],
                               read_tum_trajectory(small_run / "trajectory.txt")[1], atol=1e-7)
    state = np.load(out / "map_state.npz")
    assert sorted(state["exposure_ids"].tolist()) == sorted(np.load(small_run / "map_state.npz")["exposure_ids"])


def test_refine_errors_name_what_is_wrong(small_run, tmp_path):
    with pytest.raises(ConfigError, match="refine.poses"):
        refine_run(small_run, out=tmp_path / "a", progress=False, poses="sometimes")
    tracking_only = tmp_path / "tracking_only"
    tracking_only.mkdir()
    for name in ("config.yaml", "run_info.json", "trajectory.txt", "keyframes.txt"):
        (tracking_only / name).write_bytes((small_run / name).read_bytes())
    with pytest.raises(RunDirError, match="no map to refine"):
        refine_run(tracking_only, progress=False)
    assert main(["refine", str(tmp_path / "missing"), "-q"]) == 2


def test_a_refinement_that_fails_says_so_and_the_next_one_replaces_it(small_run, tmp_path, monkeypatch):
    import mapping.refine

    def broken(self, on_step=None):
        raise RuntimeError("disk on fire")

    out = tmp_path / "failing"
    with monkeypatch.context() as patch:
        patch.setattr(mapping.refine.Refinement, "run", broken)
        with pytest.raises(RuntimeError, match="disk on fire"):
            refine_run(small_run, out=out, progress=False, iterations=2)
    info = json.loads((out / "run_info.json").read_text())
    assert info["status"] == "failed" and "disk on fire" in info["error"] and not (out / "gaussians.ply").exists()
    refine_run(small_run, out=out, progress=False, iterations=2)          # no --overwrite needed
    assert json.loads((out / "run_info.json").read_text())["status"] == "complete"


def test_pipeline_refine_refines_the_run_it_just_made(tmp_path):
    scene = generate(tmp_path / "scene", frames=16, size=(192, 144), seed=1, progress=False)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [
        "mapping.iters_per_keyframe=4", "mapping.final_iters=5", "tracking.warmup=4", "backend.every=3",
        "data.size=[96,72]", "viz.rerun=off", "pipeline.refine=true", "refine.iterations_per_view=2",
        f"data.path={scene}", f"out={tmp_path / 'run'}"])
    run_dir = run(cfg, progress=False)
    record = json.loads((run_dir / "refined" / "refine.json").read_text())
    assert record["resolution"] == [192, 144] and record["steps"] == 2 * record["views"]
    assert json.loads((run_dir / "refined" / "metrics.json").read_text())["psnr_kf"] is not None
