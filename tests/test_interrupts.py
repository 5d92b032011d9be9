"""SIGINT / SIGTERM at points spread over every stage of `fgslam run`, in both pipeline modes.

Each case runs the CLI in a child process on a tiny synthetic scene, waits for the stage's line in the
run's run.log (progress bars off: every stage logs its start), sends the signal (and, in some cases, a
second one soon after), and checks: exit status 130 within seconds of the signal, `run_info.json` marked
interrupted with where it stopped, the files finished so far, `fgslam eval` accepting the folder and
marking its metrics partial, no temporary file left behind. The default run covers one point in the frame
loop and one after it (both signals, both modes, one a double signal); the full grid (every point x both
signals x both modes x one or two signals) is marked slow.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from conftest import REPO

from fgslam.cli import main
from fgslam.data.synth import generate

TINY = ["tracking.warmup=3", "tracking.motion_threshold=0.7", "backend.every=4", "mapping.iters_per_keyframe=3",
        "mapping.final_iters=60", "viz.rerun=save", "eval.mesh_samples=5000"]
SIGNAL_TO_EXIT_S = 20.0          # generous for a loaded 2-core machine; a case takes 1-3 s when idle

# point -> the run.log line after which the signal is sent (the stage's start or a keyframe in the loop)
POINTS = {
    "warm-up": r"keyframe 1: frame",
    "frame loop": r"keyframe 5: frame",
    "backend update": r"keyframe 8: frame",
    "final BA": r"final BA \.\.\.",
    "remaining mapping": r"mapping the last keyframes \.\.\.",
    "refinement": r"refinement \.\.\.",
    "mesh": r"mesh \.\.\.",
    "evaluation": r"eval trajectory \.\.\.",
}
# where a stop may be reported: the frame loop's steps and every stage after it
STAGES = re.compile(r"^(warm-up|frame loop), frame \d+ of \d+$|^(mapping queue|final BA|mapping the last keyframes|"
                    r"deformation|fusion|refinement|non-keyframe poses|recording|writing the trajectory and proxy "
                    r"depths|writing the map|mesh|renders|evaluation|eval [a-z -]+)$")
DEFAULT = [("backend update", "SIGINT", "async", 1), ("mesh", "SIGTERM", "sequential", 2)]
GRID = [(p, s, m, n) for p in POINTS for s in ("SIGINT", "SIGTERM") for m in ("sequential", "async") for n in (1, 2)
        if (p, s, m, n) not in DEFAULT]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("interrupts") / "scene", frames=16, size=(96, 72), seed=5)


def start_run(scene, out, *extra):
    env = {**os.environ, "PYTHONPATH": str(REPO), "TQDM_DISABLE": "1"}
    return subprocess.Popen([sys.executable, "-m", "fgslam.cli", "run", "--config", "synthetic", "--data", str(scene),
                             "--out", str(out), "-q", *TINY, *extra], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for_line(proc, log, pattern: str, timeout: float = 120.0) -> bool:
    """True once `pattern` is in `log`; False if the run ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and re.search(pattern, log.read_text()):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    raise AssertionError(f"{pattern!r} did not appear in {log} within {timeout} s")


def leftovers(folder) -> list[str]:
    """Temporary files of atomic writes (and rerun's .partial recording) anywhere under `folder`."""
    return [str(p) for p in folder.rglob(".*")]


def interrupt_case(scene, tmp_path, point: str, signame: str, mode: str, signals: int) -> dict:
    out = tmp_path / "run"
    proc = start_run(scene, out, f"pipeline.mode={mode}")
    assert wait_for_line(proc, out / "run.log", POINTS[point]), f"the run ended before {point}: {proc.communicate()}"
    sent = time.monotonic()
    proc.send_signal(getattr(signal, signame))
    if signals == 2:
        time.sleep(0.3)
        if proc.poll() is None:
            proc.send_signal(getattr(signal, signame))
    stdout, stderr = proc.communicate(timeout=60)
    elapsed = time.monotonic() - sent
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert elapsed < SIGNAL_TO_EXIT_S, elapsed
    assert "Traceback" not in stderr, stderr
    assert "PARTIAL run" in stdout and str(out) in stdout
    info = json.loads((out / "run_info.json").read_text())
    assert info["status"] == "interrupted" and info["interrupted"] is True and info["signal"] == signame
    assert STAGES.match(info["stopped_at"]), info["stopped_at"]
    assert 0 < info["frames_processed"] <= info["frames_total"] == 16
    lines = [ln for ln in (out / "trajectory.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == info["frames_processed"]
    assert len(info["keyframe_frames"]) == len((out / "keyframes.txt").read_text().splitlines()) - 1
    assert (out / "recording.rrd").exists()
    if (out / "gaussians.ply").exists():
        assert (out / "map_state.npz").exists()
    assert leftovers(out) == []
    assert main(["eval", str(out), "-q"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["partial"].startswith(f"interrupted during {info['stopped_at']} ({signame})")
    assert metrics["num_frames"] == info["frames_processed"]
    assert "Partial run" in (out / "report.md").read_text()
    assert leftovers(out) == []
    return info


@pytest.mark.parametrize("point, signame, mode, signals", DEFAULT)
def test_a_signal_at_any_stage_leaves_a_partial_run_that_eval_accepts(scene, tmp_path, point, signame, mode,
                                                                     signals):
    info = interrupt_case(scene, tmp_path, point, signame, mode, signals)
    if point == "warm-up":                 # stopped within a frame or two of the first keyframe
        assert info["frames_processed"] < 10
    if point in ("mesh", "evaluation"):    # the map was complete and is kept
        assert (tmp_path / "run" / "gaussians.ply").exists()


@pytest.mark.slow
@pytest.mark.parametrize("point, signame, mode, signals", GRID)
def test_every_point_signal_mode_and_second_signal(scene, tmp_path, point, signame, mode, signals):
    interrupt_case(scene, tmp_path, point, signame, mode, signals)
