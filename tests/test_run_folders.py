"""Output folders: a run never mixes with another, never writes into a dataset or over files it did not write."""
from __future__ import annotations

import json
import os
import stat

import pytest

from fgslam.cli import main
from fgslam.pipeline import default_run_dir
from fgslam.rundir import RunDirError, claim_run_dir, new_folder, read_status
from fgslam.runio import write_text
from fgslam.synth import generate

RUN = ["run", "--config", "synthetic", "-q", "tracking.warmup=3", "tracking.motion_threshold=0.7", "viz.rerun=off",
       "mapping.iters_per_keyframe=3", "mapping.final_iters=10", "eval.mesh_samples=5000",
       "pipeline.mode=sequential"]      # deterministic: the async map of 10 tiny frames may be too sparse to mesh


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("folders") / "scene", frames=10, size=(96, 72), seed=6)


def _tree(folder):
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in sorted(folder.rglob("*"))}


def test_claim_takes_new_and_empty_folders_and_marks_them_running(tmp_path):
    (tmp_path / "empty").mkdir()
    for out in (tmp_path / "new" / "deeper", tmp_path / "empty"):
        assert claim_run_dir(out, None) == out
        assert read_status(out)["status"] == "running" and read_status(out)["pid"] == os.getpid()


def test_claim_refuses_another_run_unless_overwrite_and_then_empties_it(tmp_path):
    out = tmp_path / "run"
    for name in ("config.yaml", "mesh.ply", "renders/kf_00000_render.png", "export-colmap/sparse/0/cameras.txt"):
        write_text(out / name, "old\n")
    with pytest.raises(RunDirError, match="holds another run .*--overwrite replaces it whole"):
        claim_run_dir(out, None)
    assert (out / "mesh.ply").read_text() == "old\n"
    claim_run_dir(out, None, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["run_info.json"]


def test_claim_refuses_files_it_did_not_write_even_with_overwrite(tmp_path):
    out = tmp_path / "mine"
    write_text(out / "trajectory.txt", "old\n")
    write_text(out / "thesis.tex", "precious\n")
    for overwrite in (False, True):
        with pytest.raises(RunDirError, match=r"holds files that fgslam run did not write \(thesis.tex\)"):
            claim_run_dir(out, None, overwrite=overwrite)
    assert (out / "thesis.tex").read_text() == "precious\n" and (out / "trajectory.txt").exists()
    with pytest.raises(RunDirError, match="is a file"):
        claim_run_dir(out / "thesis.tex", None)


def test_claim_refuses_the_dataset_folder_and_folders_inside_it(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    for out in (data, data / "runs" / "a"):
        with pytest.raises(RunDirError, match="inside the dataset folder"):
            claim_run_dir(out, data, overwrite=True)
    assert not (data / "runs").exists()
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    assert claim_run_dir(tmp_path / "beside-the-video", video)     # a video's folder is not a dataset


def test_default_run_folders_are_unique(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = default_run_dir("scene")
    first.mkdir(parents=True)
    second = default_run_dir("scene")
    assert second != first and second.name.startswith(first.name) and not second.exists()


def test_new_folder_for_synth(tmp_path):
    assert new_folder(tmp_path / "a", "fgslam synth").is_dir()
    write_text(tmp_path / "b" / "rgb.txt", "x\n")
    with pytest.raises(RunDirError, match=r"not empty \(holds rgb.txt\)"):
        new_folder(tmp_path / "b", "fgslam synth")


def test_synth_and_run_leave_a_dataset_untouched(scene, tmp_path, capsys):
    before = _tree(scene)
    assert main(["synth", "--out", str(scene), "--frames", "3", "--size", "32x24"]) == 2
    assert "not empty" in capsys.readouterr().err
    for out in (scene, scene / "run"):
        assert main([*RUN, "--data", str(scene), "--out", str(out), "--overwrite"]) == 2
        assert "inside the dataset folder" in capsys.readouterr().err
    assert _tree(scene) == before


def test_a_second_run_into_a_folder_is_refused_and_overwrite_replaces_it_whole(scene, tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*RUN, "--data", str(scene), "--out", str(out)]) == 0
    assert (out / "gaussians.ply").exists() and (out / "mesh.ply").exists()
    first = (out / "trajectory.txt").read_text()
    capsys.readouterr()
    assert main([*RUN, "--data", str(scene), "--out", str(out), "--tracking-only"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds another run (status complete)" in err and "--overwrite" in err
    assert (out / "trajectory.txt").read_text() == first
    assert main([*RUN, "--data", str(scene), "--out", str(out), "--tracking-only", "--overwrite"]) == 0
    for name in ("gaussians.ply", "gaussians.anchor.npy", "map_state.npz", "mesh.ply", "renders", "proxy_depth"):
        assert not (out / name).exists(), name          # nothing of the first run survives
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["num_gaussians"] is None and "mapping was disabled" in metrics["null_reasons"]["psnr_kf"]
    assert json.loads((out / "run_info.json").read_text())["status"] == "complete"


def test_outputs_follow_the_umask(scene, tmp_path):
    old = os.umask(0o022)
    try:
        assert main([*RUN, "--data", str(scene), "--out", str(tmp_path / "run"), "--tracking-only"]) == 0
    finally:
        os.umask(old)
    for path in (tmp_path / "run").rglob("*"):
        if path.is_file():
            assert stat.S_IMODE(path.stat().st_mode) == 0o644, path
