"""`pipeline.mode: async` maps on its own thread: tracking must not notice (the map never feeds back)."""
import json

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data.synth import generate
from fgslam.pipeline import run

TINY = ["mapping.iters_per_keyframe=8", "mapping.final_iters=20", "tracking.warmup=4", "backend.every=3",
        "viz.rerun=off"]


def test_an_async_run_gives_the_trajectory_of_the_sequential_one(tmp_path):
    scene = generate(tmp_path / "scene", frames=20, size=(128, 96), seed=4)
    runs = {}
    for mode in ("sequential", "async"):
        cfg = load_config(CONFIG_DIR / "synthetic.yaml", TINY + [f"data.path={scene}", f"out={tmp_path / mode}",
                                                                 f"pipeline.mode={mode}"])
        runs[mode] = run(cfg, progress=False)
    for name in ("trajectory.txt", "keyframes.txt"):
        assert (runs["async"] / name).read_text() == (runs["sequential"] / name).read_text(), name
    for mode, run_dir in runs.items():
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert metrics["num_gaussians"] > 0 and metrics["psnr_kf"] > 15, mode
