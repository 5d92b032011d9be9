"""End to end on a tiny synthetic sequence: every contract file, every metrics key, eval reproduces."""
import json

import pytest
from test_viz import entity_row_counts

from fgslam.cli import main
from fgslam.config import CONFIG_DIR, load_config
from fgslam.data.synth import generate
from fgslam.eval.run import METRIC_KEYS
from fgslam.pipeline import run
from mapping.ply import load_ply

CONTRACT_FILES = ["config.yaml", "trajectory.txt", "keyframes.txt", "gaussians.ply", "mesh.ply", "recording.rrd",
                  "metrics.json", "report.md", "run.log"]
TINY = ["mapping.iters_per_keyframe=8", "mapping.final_iters=20", "tracking.warmup=4", "backend.every=3"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    scene = generate(root / "scene", frames=24, size=(128, 96), seed=1)
    # sequential: the map, and so the PSNR bound below, is the same every run (async: 14.7-15.9 dB by thread
    # timing); tests/test_async.py runs the asynchronous mode
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", TINY + [f"data.path={scene}", f"out={root / 'run'}",
                                                             "pipeline.mode=sequential"])
    return run(cfg, progress=False)


def test_run_writes_the_contract(tiny_run):
    for name in CONTRACT_FILES:
        assert (tiny_run / name).exists(), name
    assert list((tiny_run / "renders").glob("kf_*_render.png"))
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics)
    for key in METRIC_KEYS:
        if metrics[key] is None:
            assert key in metrics["null_reasons"], key
    assert metrics["lpips_kf"] is None or metrics["lpips_kf"] >= 0
    assert metrics["num_frames"] == 24 and metrics["num_keyframes"] >= 3
    assert metrics["ate_rmse_m"] < metrics["ate_static_m"]
    assert metrics["psnr_kf"] > 15
    assert metrics["backend"]["ba_runs"] >= 2 and metrics["backend"]["settings"]["loop"] is True
    assert len(load_ply(tiny_run / "gaussians.ply")) == metrics["num_gaussians"] > 0
    lines = [line for line in (tiny_run / "trajectory.txt").read_text().splitlines() if not line.startswith("#")]
    assert len(lines) == 24


def test_recording_has_the_run_in_it(tiny_run):
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    info = json.loads((tiny_run / "run_info.json").read_text())
    counts = entity_row_counts(tiny_run / "recording.rrd")
    mapped = len(info["fused_keyframes"])
    # one camera pose per new keyframe; one set of fusion maps and one map snapshot per mapped keyframe
    assert counts["world/camera"] == metrics["num_keyframes"]
    for entity in ["keyframes/image", "keyframes/mv_depth", "keyframes/proxy_depth", "keyframes/count",
                   "keyframes/w_mv", "world/map"]:
        assert counts[entity] == mapped, entity
    assert counts["world/trajectory/estimate"] == metrics["num_keyframes"] + 1   # + the final full trajectory
    assert counts["world/trajectory/gt"] == 1
    assert counts["world/graph/edges"] >= 1
    assert counts["timings/tracking"] >= metrics["num_keyframes"]


def test_eval_reproduces_metrics(tiny_run):
    before = json.loads((tiny_run / "metrics.json").read_text())
    assert main(["eval", str(tiny_run)]) == 0          # the user's command
    after = json.loads((tiny_run / "metrics.json").read_text())
    for key in METRIC_KEYS:
        if isinstance(before[key], float):
            assert after[key] == pytest.approx(before[key], rel=1e-6), key
        else:
            assert after[key] == before[key], key


def test_async_mode_and_tracking_only(tmp_path):
    scene = generate(tmp_path / "scene", frames=16, size=(128, 96), seed=2)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", TINY + [f"data.path={scene}", f"out={tmp_path / 'async'}",
                                                             "pipeline.mode=async", "viz.rerun=off"])
    run_dir = run(cfg, progress=False)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["num_gaussians"] > 0 and not (run_dir / "recording.rrd").exists()
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", TINY + [f"data.path={scene}", f"out={tmp_path / 'trk'}"])
    run_dir = run(cfg, tracking_only=True, progress=False)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert not (run_dir / "gaussians.ply").exists() and metrics["psnr_kf"] is None
    assert "mapping was disabled" in metrics["null_reasons"]["psnr_kf"]
    assert metrics["ate_rmse_m"] < metrics["ate_static_m"]


def test_own_images_without_ground_truth(tmp_path):
    import shutil

    import yaml

    scene = generate(tmp_path / "scene", frames=16, size=(128, 96), seed=3)
    folder = tmp_path / "phone"
    shutil.copytree(scene / "rgb", folder)
    cam = yaml.safe_load((scene / "camera.yaml").read_text())
    intrinsics = f"[{cam['fx']},{cam['fy']},{cam['cx']},{cam['cy']}]"
    cfg = load_config(CONFIG_DIR / "folder.yaml", TINY + [f"data.path={folder}", f"out={tmp_path / 'run'}",
                                                          f"data.intrinsics={intrinsics}", "data.pixels=null",
                                                          "data.size=null", "viz.rerun=off"])
    run_dir = run(cfg, progress=False)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    for key in ["ate_rmse_m", "ate_static_m", "are_rmse_deg"]:
        assert metrics[key] is None and "no GT poses" in metrics["null_reasons"][key]
    for key in ["depth_l1_m", "proxy_depth_l1_m", "mesh_acc_m"]:
        assert metrics[key] is None and metrics["null_reasons"][key]
    assert metrics["psnr_kf"] is not None and metrics["num_frames"] == 16
    for name in ["trajectory.txt", "keyframes.txt", "gaussians.ply", "mesh.ply", "report.md"]:
        assert (run_dir / name).exists(), name
