"""End to end on a tiny synthetic sequence: every contract file, every metrics key, eval reproduces."""
import json

import pytest
from plyfile import PlyData

from fgslam.config import CONFIG_DIR, load_config
from fgslam.evaluate import METRIC_KEYS, evaluate_run_dir
from fgslam.pipeline import run
from fgslam.synth import generate

CONTRACT_FILES = ["config.yaml", "trajectory.txt", "keyframes.txt", "gaussians.ply", "mesh.ply", "recording.rrd",
                  "metrics.json", "report.md"]
TINY = ["mapping.iters_per_keyframe=8", "mapping.final_iters=20", "tracking.warmup=4",
        "backend.loop=false", "backend.global_ba=false"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    scene = generate(root / "scene", frames=24, size=(128, 96), seed=1)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", TINY + [f"data.path={scene}", f"out={root / 'run'}"])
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
    vertices = PlyData.read(str(tiny_run / "gaussians.ply"))["vertex"]
    assert vertices.count == metrics["num_gaussians"]
    assert {"x", "y", "z", "f_dc_0", "opacity", "scale_0", "rot_0"} <= set(vertices.data.dtype.names)
    lines = [l for l in (tiny_run / "trajectory.txt").read_text().splitlines() if not l.startswith("#")]
    assert len(lines) == 24


def test_eval_reproduces_metrics(tiny_run):
    before = json.loads((tiny_run / "metrics.json").read_text())
    after = evaluate_run_dir(tiny_run, progress=False)
    for key in METRIC_KEYS:
        if isinstance(before[key], float):
            assert after[key] == pytest.approx(before[key], rel=1e-6), key
        else:
            assert after[key] == before[key], key
