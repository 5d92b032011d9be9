"""A run that fails part-way writes what it had finished, says why in run_info.json and on one line, and exits
non-zero; a killed run leaves a folder that says it is incomplete."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from conftest import REPO

from fgslam.cli import main
from fgslam.data.synth import generate

RUN = ["run", "--config", "synthetic", "-q", "tracking.warmup=3", "tracking.motion_threshold=0.7", "backend.every=4",
       "viz.rerun=save", "mapping.iters_per_keyframe=3", "mapping.final_iters=10", "eval.mesh_samples=5000"]
FRAMES = 16


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("failures") / "scene", frames=FRAMES, size=(96, 72), seed=7)


def _frames(run_dir) -> int:
    return sum(not line.startswith("#") for line in (run_dir / "trajectory.txt").read_text().splitlines())


def failed_run(capsys, out, *argv) -> tuple[int, str, dict]:
    status = main([*RUN, "--out", str(out), *argv])
    err = capsys.readouterr().err
    assert err.count("fgslam run: error: ") == 1 and "Traceback" not in err, err
    err = err.strip().splitlines()[-1]                                  # one line (after any library warning)
    assert err.startswith("fgslam run: error: "), err
    info = json.loads((out / "run_info.json").read_text())
    assert info["status"] == "failed" and info["interrupted"] is False
    assert "Traceback" in (out / "run.log").read_text()
    assert [str(p) for p in out.rglob(".*")] == []                       # no temporary file, no .partial recording
    return status, err, info


def _fail_on_call(n: int, error: BaseException):
    """A replacement method that works `n - 1` times, then raises `error`."""
    calls = {"n": 0}

    def wrap(original):
        def method(*args, **kwargs):
            calls["n"] += 1
            if calls["n"] >= n:
                raise error
            return original(*args, **kwargs)
        return method
    return wrap


def test_a_corrupt_frame_mid_run_keeps_the_frames_before_it(scene, tmp_path, capsys):
    data = tmp_path / "scene"
    shutil.copytree(scene, data)
    frame = sorted((data / "rgb").iterdir())[10]
    frame.write_bytes(frame.read_bytes()[:200])                          # a truncated PNG
    status, err, info = failed_run(capsys, tmp_path / "run", "--data", str(data), "pipeline.mode=sequential")
    assert status == 2 and str(frame) in err and "failed during frame loop, frame 11 of 16" in err
    assert info["stopped_at"] == "frame loop, frame 11 of 16" and str(frame) in info["error"]
    assert info["frames_processed"] == 10 == _frames(tmp_path / "run")
    assert (tmp_path / "run" / "gaussians.ply").exists() and (tmp_path / "run" / "recording.rrd").exists()
    assert main(["eval", str(tmp_path / "run"), "-q"]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["partial"].startswith("failed during frame loop, frame 11 of 16 (DatasetError: ")
    assert metrics["num_frames"] == 10 and metrics["psnr_kf"] is not None


def test_a_backend_error_keeps_the_trajectory(scene, tmp_path, capsys, monkeypatch):
    from fgslam.backend import Backend
    monkeypatch.setattr(Backend, "maybe_run", _fail_on_call(3, RuntimeError("indeterminant system"))(
        Backend.maybe_run))
    status, err, info = failed_run(capsys, tmp_path / "run", "--data", str(scene), "--tracking-only")
    assert status == 1 and "RuntimeError: indeterminant system" in err and "run.log" in err
    assert info["error"] == "RuntimeError: indeterminant system"
    assert info["stopped_at"].startswith(("warm-up, frame", "frame loop, frame"))
    assert _frames(tmp_path / "run") == info["frames_processed"] > 0
    assert main(["eval", str(tmp_path / "run"), "-q"]) == 0


@pytest.mark.parametrize("plugin, message", [
    ("raising", "plug-in 'plugin_fixtures:raising' failed in pose_factors: ValueError: the wheel odometry log ended"),
    ("not_a_factor", "plug-in 'plugin_fixtures:not_a_factor': pose_factors returned a ndarray, not a gtsam factor"),
])
def test_a_failing_graph_plugin_is_named_and_the_trajectory_kept(scene, tmp_path, capsys, plugin, message):
    status, err, info = failed_run(capsys, tmp_path / "run", "--data", str(scene), "--tracking-only",
                                   f"graph.plugins=[plugin_fixtures:{plugin}]")
    assert status == 2 and message in err and message in info["error"]
    assert _frames(tmp_path / "run") >= info["frames_processed"] > 0     # with the frame being tracked
    assert main(["eval", str(tmp_path / "run"), "-q"]) == 0


@pytest.mark.parametrize("mode", [pytest.param("sequential", marks=pytest.mark.slow), "async"])
def test_out_of_memory_in_mapping_keeps_the_map_so_far(scene, tmp_path, capsys, monkeypatch, mode):
    from mapping.mapper import Mapper
    monkeypatch.setattr(Mapper, "optimize", _fail_on_call(3, torch.OutOfMemoryError("CUDA out of memory"))(
        Mapper.optimize))
    status, err, info = failed_run(capsys, tmp_path / "run", "--data", str(scene), f"pipeline.mode={mode}")
    assert status == 1 and "OutOfMemoryError" in err and "out of memory" in info["error"]
    assert info["frames_processed"] == _frames(tmp_path / "run") > 0
    assert (tmp_path / "run" / "gaussians.ply").exists() and len(info["fused_keyframes"]) >= 3
    assert main(["eval", str(tmp_path / "run"), "-q"]) == 0


def test_a_failure_after_the_frame_loop_keeps_everything_before_it(scene, tmp_path, capsys, monkeypatch):
    import mapping.tsdf
    monkeypatch.setattr(mapping.tsdf, "mapper_mesh", _fail_on_call(1, MemoryError())(mapping.tsdf.mapper_mesh))
    status, err, info = failed_run(capsys, tmp_path / "run", "--data", str(scene))
    assert status == 1 and "failed during mesh: MemoryError" in err
    assert info["stopped_at"] == "mesh" and info["frames_processed"] == FRAMES == _frames(tmp_path / "run")
    assert (tmp_path / "run" / "gaussians.ply").exists() and not (tmp_path / "run" / "mesh.ply").exists()
    assert main(["eval", str(tmp_path / "run"), "-q"]) == 0
    assert "no mesh.ply" in json.loads((tmp_path / "run" / "metrics.json").read_text())["null_reasons"]["mesh_acc_m"]


def test_a_map_too_sparse_to_mesh_completes_without_a_mesh(scene, tmp_path, capsys, monkeypatch):
    import open3d as o3d

    import mapping.tsdf
    monkeypatch.setattr(mapping.tsdf, "mapper_mesh", lambda *args: o3d.geometry.TriangleMesh())
    out = tmp_path / "run"
    assert main([*RUN, "--data", str(scene), "--out", str(out)]) == 0
    assert "no mesh.ply" in (out / "run.log").read_text() and not (out / "mesh.ply").exists()
    assert json.loads((out / "run_info.json").read_text())["status"] == "complete"
    assert "no mesh.ply" in json.loads((out / "metrics.json").read_text())["null_reasons"]["mesh_acc_m"]


def test_a_killed_run_leaves_a_folder_that_says_it_is_incomplete(scene, tmp_path, capsys):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO), "TQDM_DISABLE": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "fgslam.cli", *RUN, "--data", str(scene), "--out", str(out)],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not ((out / "run.log").exists() and "keyframe 2:" in (out / "run.log").read_text()):
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before it could be killed"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    info = json.loads((out / "run_info.json").read_text())
    assert info["status"] == "running" and info["pid"] == proc.pid
    assert main(["eval", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("fgslam eval: error:") == 1 and "the run never finished (killed, or still running" in err
    assert main([*RUN, "--data", str(scene), "--out", str(out)]) == 2
    assert "holds another run (status running)" in capsys.readouterr().err
