"""Output folders: a run never mixes with another, never writes into a dataset or over files it did not write."""
from __future__ import annotations

import copy
import json
import os
import stat

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fgslam.cli import main
from fgslam.config import load_config
from fgslam.data.synth import generate
from fgslam.pipeline import default_run_dir
from fgslam.rundir import RUN_ENTRIES, RunDir, RunDirError, claim_run_dir, new_folder, read_status
from fgslam.runtime.files import write_text
from mapping.mapper import Mapper
from mapping.ply import anchor_path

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


# the run directory's files as README "Outputs" and DESIGN "CLI and outputs" name them
CONTRACT = {"config": "config.yaml", "run_info": "run_info.json", "log": "run.log", "trajectory": "trajectory.txt",
            "keyframes": "keyframes.txt", "map": "gaussians.ply", "map_anchors": "gaussians.anchor.npy",
            "map_state": "map_state.npz", "mesh": "mesh.ply", "proxy_depth": "proxy_depth", "renders": "renders",
            "recording": "recording.rrd", "mono_priors": "mono_priors", "metrics": "metrics.json",
            "report": "report.md", "trajectory_plot": "trajectory.png", "batch_record": "batch.json",
            "batch_traceback": "batch_traceback.txt", "refined": "refined", "refine_record": "refine.json"}


def test_run_dir_names_the_contract(tmp_path):
    run = RunDir(tmp_path)
    for attribute, name in CONTRACT.items():
        assert getattr(RunDir, attribute) == name and getattr(run, attribute) == tmp_path / name, attribute
    assert RUN_ENTRIES == set(CONTRACT.values())
    assert anchor_path(run.map) == run.map_anchors                 # the name mapping/ply.py gives the sidecar
    assert run.export("colmap") == tmp_path / "export-colmap"
    assert run.proxy_depth_file(3) == tmp_path / "proxy_depth" / "00003.npy"
    assert run.render_file(12, RunDir.PROXY_RENDER) == tmp_path / "renders" / "kf_00012_proxy_wmv.png"


def test_run_dir_reads_back_what_it_writes(tmp_path):
    run = RunDir(tmp_path / "run")
    cfg = load_config(None, ["data.path=/data/scene", "seed=3", f"out={run.path}", "mapping.backend=cpu",
                             "mapping.init_stride=4"])
    run.write_config(cfg)
    assert run.read_config() == cfg
    older = copy.deepcopy(cfg)              # a run written before these keys existed reads with base.yaml's values
    del older["refine"], older["data"]["camera_model"]
    run.write_config(older)
    assert run.read_config() == cfg
    run.write_run_info({"status": "complete", "frames_processed": np.int64(7), "keyframe_frames": np.arange(3)})
    assert run.read_run_info() == {"status": "complete", "frames_processed": 7, "keyframe_frames": [0, 1, 2]}
    run.write_metrics({"ate_rmse_m": np.float32(0.5), "psnr_kf": None})
    assert run.read_metrics() == {"ate_rmse_m": 0.5, "psnr_kf": None}
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
    poses[:, :3, 3] = rng.normal(size=(5, 3))
    times = 100.0 + np.arange(5) / 30
    run.write_trajectory(times, poses)
    run.write_keyframes(times[::2], poses[::2])
    for (read_times, read_poses), (t, T) in ((run.read_trajectory(), (times, poses)),
                                             (run.read_keyframes(), (times[::2], poses[::2]))):
        assert np.allclose(read_times, t, atol=1e-6) and np.allclose(read_poses, T, atol=1e-8)
    mapper = Mapper(cfg["mapping"])
    mapper.add_keyframe(0, torch.rand(3, 12, 16), torch.full((12, 16), 2.0), np.eye(4), (14.0, 14.0, 7.5, 5.5))
    run.write_map(mapper)
    loaded = run.read_map(cfg["mapping"])
    assert loaded.num_gaussians == mapper.num_gaussians > 0 and loaded.scene_scale == mapper.scene_scale == 2.0
    assert torch.equal(loaded.model.params["means"], mapper.model.params["means"].detach())
    assert sorted(p.name for p in run.path.iterdir()) == sorted(    # every write atomic: no temporary left
        CONTRACT[k] for k in ("config", "run_info", "metrics", "trajectory", "keyframes", "map", "map_anchors",
                              "map_state"))


def test_run_dir_lists_proxy_depths_and_renders_by_keyframe(tmp_path):
    run = RunDir(tmp_path)
    for k in (10, 2):
        write_text(run.proxy_depth_file(k), "")
        write_text(run.render_file(k), "")
    write_text(run.render_file(2, RunDir.PROXY_RENDER), "")
    assert run.proxy_depths() == {2: run.proxy_depth_file(2), 10: run.proxy_depth_file(10)}
    assert list(run.render_files()) == [2, 10]
    assert run.render_files(RunDir.PROXY_RENDER) == {2: run.render_file(2, RunDir.PROXY_RENDER)}
