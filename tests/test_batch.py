"""`fgslam batch`: a sweep on a local Ray with 2 CPUs gives the runs `fgslam run` gives, resumes without
starting a task, redoes only what is missing, and records a failing run as a row with its error.

The spec checks and the tables need no Ray; the sweeps skip without it (`pip install 'fgslam[batch]'`).
"""
from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

import pytest

import fgslam.batch.engine as engine
from fgslam.batch import SpecError, load_spec, run_batch
from fgslam.batch.state import write_record
from fgslam.batch.table import write_tables
from fgslam.cli import main

TIMING_KEYS = {"runtime_s", "fps"}
TINY = ["--tracking-only", "tracking.warmup=4", "viz.rerun=off"]
SCENE = {"frames": 12, "size": "96x72"}


def _spec(tmp_path: Path, text: str, name: str = "spec.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "results.csv") as fh:
        return {row["run"]: row for row in csv.DictReader(fh)}


def _metrics(folder: Path) -> dict:
    """metrics.json without its timings."""
    metrics = json.loads((folder / "metrics.json").read_text())
    metrics["backend"].pop("seconds")
    return {key: value for key, value in metrics.items() if key not in TIMING_KEYS}


# ------------------------------------------------------------------------------------- spec, no Ray

@pytest.mark.parametrize("text, message", [
    ("datasets: [{path: x}]\nconfg: tum\n", "unknown key 'confg'"),
    ("datasets: [{path: x}, {path: y, colour: 1}]\n", "datasets[1]: unknown key 'colour'"),
    ("datasets: [{path: x, synth: {frames: 3}}]\n", "datasets[0]: give exactly one of path"),
    ("datasets: [{synth: {frams: 3}}]\n", "datasets[0].synth: fgslam synth: unrecognized arguments: --frams 3"),
    ("datasets: [{path: x}]\noverrides: {tracking.nope: [1, 2]}\n", "unknown key 'tracking.nope'"),
    ("datasets: [{path: x}]\noverrides: {tracking.motion_threshold: [fast]}\n", "tracking.motion_threshold expects"),
    ("datasets: [{path: x, frames: 5}]\n", "datasets[0].frames: expected a quoted string"),
    ("datasets: [{path: x}]\nconfig: [tum, nosuch]\n", "config[1]: config file not found: nosuch"),
    ("datasets: [{path: x}]\nargs: [--frames, '0:5']\n", "args: --frames is set by the spec"),
    ("datasets: [{path: x}]\nrepeats: 0\n", "repeats: expected an integer >= 1"),
    ("datasets: [{path: a/x}, {path: b/x}]\n", "two runs would share the folder x--base--r0"),
    ("datasets: [{synth: {seed: 1}, name: s}, {synth: {seed: 2}, name: s, frames: '0:5'}]\n",
     "datasets[1]: the scene name 's' is also that of datasets[0]"),
])
def test_spec_errors_name_the_entry(tmp_path, text, message):
    path = _spec(tmp_path, text)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(info.value).startswith(f"{path}: ") and message in str(info.value)


def test_runs_are_every_combination_with_stable_names(tmp_path):
    spec = load_spec(_spec(tmp_path, """
datasets: [{path: data/fr1, frames: "1:200", name: fr1}, {synth: {frames: 12, loop: true}}]
config: [tum, synthetic]
overrides: {tracking.motion_threshold: [1.0, 2.0], mapping.window: 3}
repeats: 2
args: [--tracking-only]
"""), tmp_path / "out")
    assert len(spec.runs) == 2 * 2 * 2 * 2
    first = spec.runs[0]
    assert first.name == "fr1.f1-200--tum--motion_threshold=1.0--window=3--r0"
    assert first.folder == tmp_path / "out" / "runs" / first.name
    assert spec.runs[-1].name == "synth-frames12-loop--synthetic--motion_threshold=2.0--window=3--r1"
    assert spec.runs[-1].scene.folder == tmp_path / "out" / "scenes" / "synth-frames12-loop"
    assert "seed=1" in spec.runs[1].argv and not any(a.startswith("seed=") for a in first.argv)
    assert load_spec(spec.path, tmp_path / "out").runs == spec.runs          # the same names every time


def test_tables_hold_every_run_and_the_spread_over_repeats(tmp_path):
    spec = load_spec(_spec(tmp_path, """
datasets: [{path: data/x}]
overrides: {tracking.motion_threshold: [1.0, 2.0]}
repeats: 2
table: [{metric: ate_rmse_m, label: ATE (cm), scale: 100}, num_keyframes]
"""), tmp_path / "out")
    a0, a1, b0, b1 = spec.runs
    for run, ate in ((a0, 0.01), (a1, 0.03), (b0, 0.05)):
        run.folder.mkdir(parents=True)
        (run.folder / "metrics.json").write_text(json.dumps({"ate_rmse_m": ate, "num_keyframes": 7,
                                                             "flow": "dis", "null_reasons": {}}))
        write_record(run, "ok", wall_s=1.0)
    b1.folder.mkdir(parents=True)
    write_record(b1, "failed", "datasets[0]: DatasetError: broken\nsecond line")
    rows = {row["run"]: row for row in write_tables(spec)}
    assert set(rows) == {run.name for run in spec.runs}
    assert rows[a0.name]["ate_rmse_m"] == 0.01 and rows[a0.name]["flow"] == "dis"
    assert "null_reasons" not in rows[a0.name]                               # scalars only
    assert rows[b1.name]["status"] == "failed" and "ate_rmse_m" not in rows[b1.name]
    assert _rows(spec.out)[b1.name]["error"] == "datasets[0]: DatasetError: broken\nsecond line"
    md = (spec.out / "results.md").read_text()
    assert "| x | base | tracking.motion_threshold=1.0 | 2 / 2 | 2 ± 1.4 | 7 ± 0 |" in md
    assert "| x | base | tracking.motion_threshold=2.0 | 1 / 2 | 5 | 7 |" in md
    assert f"- {b1.name}: failed: datasets[0]: DatasetError: broken second line" in md


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[1] / "bench" / "specs").glob("*.yaml")),
                         ids=lambda p: p.name)
def test_the_bench_specs_load(path, tmp_path):
    assert load_spec(path, tmp_path).runs


def test_without_ray_the_batch_says_what_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)                # `import ray` raises ImportError
    spec = _spec(tmp_path, f"datasets: [{{path: {tmp_path}}}]\n")
    assert main(["batch", str(spec), "--out", str(tmp_path / "out"), "-q"]) == 2
    assert "Ray, which is not installed: pip install 'fgslam[batch]'" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ sweeps on Ray

@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason="needs Ray: pip install 'fgslam[batch]'")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sweep(local_ray, tmp_path_factory):
    """2 tiny synthetic sequences x 2 overrides, run once; its spec and wall time."""
    tmp = tmp_path_factory.mktemp("batch")
    spec_path = _spec(tmp, f"""
datasets: [{{synth: {dict(SCENE, seed=3)}, name: a}}, {{synth: {dict(SCENE, seed=4)}, name: b}}]
config: synthetic
overrides: {{tracking.motion_threshold: [0.7, 1.0]}}
args: {TINY}
""")
    since = time.perf_counter()
    spec = run_batch(spec_path, out=tmp / "out", progress=False)
    return spec, time.perf_counter() - since


def test_sweep_gives_the_runs_of_fgslam_run(sweep, tmp_path):
    spec, _ = sweep
    rows = _rows(spec.out)
    assert sorted(rows) == sorted(run.name for run in spec.runs) and len(rows) == 4
    for run in spec.runs:
        assert rows[run.name]["status"] == "ok", rows[run.name]["error"]
        argv = list(run.argv)
        argv[argv.index("--out") + 1] = str(tmp_path / run.name)
        assert main(argv) == 0                                   # the same run through `fgslam run`
        alone = _metrics(tmp_path / run.name)
        assert _metrics(run.folder) == alone
        assert (run.folder / "trajectory.txt").read_bytes() == (tmp_path / run.name / "trajectory.txt").read_bytes()
        assert float(rows[run.name]["ate_rmse_m"]) == alone["ate_rmse_m"]
        assert int(rows[run.name]["num_keyframes"]) == alone["num_keyframes"]
    assert len({_metrics(run.folder)["num_keyframes"] for run in spec.runs}) > 1    # the overrides act


def test_sweep_resumes_without_a_task_and_redoes_only_what_is_missing(sweep, monkeypatch):
    spec, first_s = sweep
    stamps = {run.name: (run.folder / "metrics.json").stat().st_mtime_ns for run in spec.runs}

    def no_task(*args, **kwargs):
        raise AssertionError("a finished sweep started a task")

    with monkeypatch.context() as patch:
        patch.setattr(engine, "run_all", no_task)
        since = time.perf_counter()
        run_batch(spec.path, out=spec.out, progress=False)
        assert time.perf_counter() - since < 0.2 * first_s

    redone = []
    real = engine.run_all
    monkeypatch.setattr(engine, "run_all", lambda spec, todo, *a, **k: redone.extend(todo) or real(spec, todo, *a, **k))
    gone = spec.runs[2]
    for path in sorted(gone.folder.iterdir()):
        path.unlink()
    gone.folder.rmdir()
    run_batch(spec.path, out=spec.out, progress=False)
    assert [run.name for run in redone] == [gone.name]
    assert all((run.folder / "metrics.json").stat().st_mtime_ns == stamps[run.name] for run in spec.runs if run != gone)
    assert _rows(spec.out)[gone.name]["status"] == "ok"


def test_a_failing_run_is_a_row_and_the_others_finish(sweep, tmp_path):
    scene = sweep[0].runs[0].scene.folder
    spec = run_batch(_spec(tmp_path, f"""
datasets:
  - {{path: {scene}}}
  - {{path: {tmp_path / 'nowhere'}}}
  - {{path: {scene}, frames: "40:50", name: late}}
  - {{synth: {{path: corridor, loop: true}}, name: unrenderable}}
config: synthetic
args: {TINY}
"""), out=tmp_path / "out", progress=False)
    rows = _rows(spec.out)
    good, missing, late, unrendered = (rows[run.name] for run in spec.runs)
    assert good["status"] == "ok" and float(good["ate_rmse_m"]) >= 0
    assert missing["status"] == "failed" and missing["error"].startswith("datasets[1]: DatasetError: ")
    assert "nowhere: no such dataset folder" in missing["error"]
    assert late["status"] == "failed"
    assert "datasets[2]: DatasetError: data.frames='40:50' selects no frames" in late["error"]
    assert unrendered["status"] == "failed" and unrendered["error"].startswith("datasets[3]: UsageError: ")
    assert "--loop and --laps are for --path orbit" in unrendered["error"]
    md = (spec.out / "results.md").read_text()
    assert "| late.f40-50 | synthetic | 0 / 1 |" in md and "nowhere: no such dataset folder" in md

    (spec.out / "results.csv").unlink()
    assert main(["batch", str(spec.path), "--out", str(spec.out), "--table-only", "-q"]) == 0
    assert _rows(spec.out) == rows
