"""Every user error is one line on stderr naming the file, key or flag, with exit status 2, never a traceback."""
from __future__ import annotations

import importlib.util
import json
import shutil

import pytest
import torch
import yaml

from fgslam.cli import main
from fgslam.config import CONFIG_DIR, load_config
from fgslam.config_files import dump
from fgslam.data.synth import generate
from mapping.gaussians import GaussianModel
from mapping.ply import save_ply

GT_LINE = "1.000000 0 0 0 0 0 0 1\n2.000000 1 0 0 0 0 0 1\n3.000000 1 1 0 0 0 0 1\n4.000000 0 1 1 0 0 0 1\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The folders and files the cases point at (names only: each case formats its argv with them)."""
    root = tmp_path_factory.mktemp("user_errors")
    scene = generate(root / "scene", frames=6, size=(64, 48), seed=8)
    paths = {"root": root, "scene": scene, "missing": root / "missing"}

    def scene_with(name: str, edit) -> None:
        copy = root / name
        shutil.copytree(scene, copy)
        edit(copy)
        paths[name] = copy

    def swap_lines(path, a, b):
        lines = path.read_text().splitlines(keepends=True)
        lines[a], lines[b] = lines[b], lines[a]
        path.write_text("".join(lines))

    def replace_token(path, line, token):
        lines = path.read_text().splitlines(keepends=True)
        fields = lines[line].split()
        lines[line] = " ".join([fields[0], token, *fields[2:]]) + "\n"
        path.write_text("".join(lines))

    first_data_line = next(i for i, ln in enumerate((scene / "rgb.txt").read_text().splitlines())
                           if not ln.startswith("#"))
    paths["rgb_line"] = first_data_line + 3         # 1-based number of the 3rd data line (swapped with the 2nd)
    scene_with("unsorted", lambda d: swap_lines(d / "rgb.txt", first_data_line + 1, first_data_line + 2))
    gt_first = next(i for i, ln in enumerate((scene / "groundtruth.txt").read_text().splitlines())
                    if not ln.startswith("#"))
    paths["gt_line"] = gt_first + 2
    scene_with("gt_token", lambda d: replace_token(d / "groundtruth.txt", gt_first + 1, "1.2x"))
    scene_with("gt_nan", lambda d: replace_token(d / "groundtruth.txt", gt_first + 1, "nan"))
    lines = (scene / "rgb.txt").read_text().splitlines(keepends=True)
    scene_with("few_frames", lambda d: (d / "rgb.txt").write_text("".join(lines[:first_data_line + 3])))
    paths["lost_png"] = root / "lost_frame" / lines[first_data_line + 3].split()[1]
    scene_with("lost_frame", lambda d: (d / lines[first_data_line + 3].split()[1]).unlink())

    for name, text in {"gt.txt": GT_LINE, "est_bad.txt": GT_LINE.replace("2.000000 1 0", "2.000000 one 0"),
                       "est_empty.txt": "# x\n",
                       "est_unsorted.txt": "".join(sorted(GT_LINE.splitlines(keepends=True), reverse=True)),
                       "est_nan.txt": GT_LINE.replace("3.000000 1 1 0", "3.000000 1 inf 0"),
                       "binary.txt": None, "bad.yaml": "tracking: [unclosed\n",
                       "fixes_bad.txt": GT_LINE.replace("3.000000 1 1 0", "3.000000 1 1 z"),
                       "fixes_late.txt": GT_LINE.replace("1.000000", "91.000000").replace("2.000000", "92.000000")
                       .replace("3.000000", "93.000000").replace("4.000000", "94.000000"),
                       "cameras_fov.txt": "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 FOV 64 48 50 50 32 24 0.9\n",
                       "camchain_no_cam0.yaml": f"cam1:\n{CAM0}",
                       "camchain_752.yaml": f"cam0:\n{CAM0}".replace("[64, 48]", "[752, 480]")}.items():
        path = root / name
        path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe") if text is None else path.write_text(text)
        paths[name.replace(".", "_")] = path

    kitti = root / "kitti_no_calib" / "sequences" / "00"          # times.txt and image_0/, calib.txt missing
    (kitti / "image_0").mkdir(parents=True)
    for n, image in enumerate(sorted((scene / "rgb").iterdir())[:2]):
        shutil.copy(image, kitti / "image_0" / f"{n:06d}.png")
    (kitti / "times.txt").write_text("0.0\n0.1\n")
    paths["kitti_no_calib"] = kitti
    euroc = root / "euroc_truncated" / "mav0"                     # cam0/data.csv cut off inside its last row
    (euroc / "cam0" / "data").mkdir(parents=True)
    shutil.copy(sorted((scene / "rgb").iterdir())[0], euroc / "cam0" / "data" / "1403636579763555584.png")
    (euroc / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n1403636579763555584,1403636579763555584.png\n"
                                             "14036365798")
    paths["euroc_truncated"] = euroc
    fisheye = root / "fisheye_5"                                  # a fisheye camera.yaml with 5 coefficients
    fisheye.mkdir()
    for image in sorted((scene / "rgb").iterdir())[:2]:
        shutil.copy(image, fisheye / image.name)
    (fisheye / "camera.yaml").write_text("fx: 40\nfy: 40\ncx: 31.5\ncy: 23.5\nwidth: 64\nheight: 48\n"
                                         "model: fisheye\ndistortion: [0.1, 0.01, 0.0, 0.0, 0.001]\n")
    paths["fisheye_5"] = fisheye
    if HAVE_ROSBAGS:
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_typestore
        store = get_typestore(Stores.ROS1_NOETIC)
        with Writer(root / "chatter.bag") as writer:                  # a bag without any image topic
            chatter = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
            writer.write(chatter, 1, store.serialize_ros1(store.types["std_msgs/msg/String"](data="hi"),
                                                          "std_msgs/msg/String"))
        paths["bag"] = root / "chatter.bag"

    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}"])
    info = {"status": "complete", "keyframe_frames": [0, 2], "frames_processed": 6, "frames_total": 6,
            "runtime_s": 1.0, "fps": 6.0, "rejected_updates": 0}
    for name, files_ in {
        "run_bad_info": {"config.yaml": dump(cfg), "run_info.json": "{not json", "trajectory.txt": GT_LINE},
        "run_bad_config": {"config.yaml": "data: [", "run_info.json": json.dumps(info), "trajectory.txt": GT_LINE},
        "run_killed": {"config.yaml": dump(cfg), "run_info.json": json.dumps({"status": "running", "stage": "x",
                                                                               "pid": 1})},
        "run_bad_trajectory": {"config.yaml": dump(cfg), "run_info.json": json.dumps(info),
                               "trajectory.txt": GT_LINE.replace("2.000000 1 0", "2.000000 1 x"),
                               "keyframes.txt": GT_LINE},
        "run_no_info": {"config.yaml": dump(cfg)},
        "run_mapped": {"config.yaml": dump(cfg), "trajectory.txt": (scene / "groundtruth.txt").read_text()},
    }.items():
        folder = root / name
        folder.mkdir()
        for filename, text in files_.items():
            (folder / filename).write_text(text)
        paths[name] = folder
    model = GaussianModel()
    model.replace({"means": torch.rand(20, 3) + torch.tensor([0.0, 0.0, 2.0]), "log_scales": torch.full((20, 3), -3.0),
                   "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(20, 1), "opacity_logits": torch.zeros(20),
                   "sh_dc": torch.zeros(20, 3), "sh_rest": torch.zeros(20, 0, 3)}, torch.zeros(20, dtype=torch.int64))
    save_ply(paths["run_mapped"] / "gaussians.ply", model)
    return paths


CAM0 = ("  camera_model: pinhole\n  intrinsics: [40, 40, 31.5, 23.5]\n  distortion_model: radtan\n"
        "  distortion_coeffs: [0.01, 0.0, 0.0, 0.0]\n  resolution: [64, 48]\n")    # a Kalibr camchain's camera
HAVE_ROSBAGS = importlib.util.find_spec("rosbags") is not None
RUN = ["run", "--config", "synthetic", "-q", "viz.rerun=off"]
DETECTED = ["run", "-q", "viz.rerun=off"]              # data.kind from the layout
EXPORT = ["export", "{run_mapped}", "--to", "colmap", "--out", "{out}", "-q"]
# (argv, what the message must name); {name} is a path from `files`, {out} a fresh run folder
CASES = [
    (["run", "--config", "nope"], "nope"),
    ([*RUN, "tracking.flw=dis"], "tracking.flw"),
    ([*RUN, "tracking.flow=foo"], "tracking.flow"),
    ([*RUN, "tracking.warmup=abc"], "tracking.warmup"),
    ([*RUN, "data.rolling_shutter=-0.01"], "data.rolling_shutter"),
    ([*RUN, "pipeline.mode=fast"], "pipeline.mode"),
    ([*RUN, "pipeline.realtime=maybe"], "pipeline.realtime"),
    ([*RUN, "fusion.mode=best"], "fusion.mode"),
    ([*RUN, "mono.kind=midas"], "mono.kind"),
    ([*RUN, "viz.rerun=maybe"], "viz.rerun"),
    ([*RUN, "mapping.final_iters=-5"], "mapping.final_iters"),
    (["run", "--config", "{bad_yaml}"], "bad.yaml"),
    ([*RUN, "--data", "{missing}"], "missing"),
    ([*RUN, "--data", "{scene}", "--frames", "9:3"], "data.frames"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "tracking.source=file"], "tracking.trajectory_file"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "mono.kind=dpt"], "mono.weights"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "tracking.flow=raft"], "tracking.allow_download"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "tracking.flow=dis", "tracking.weights={gt_txt}"],
     "tracking.weights"),
    ([*RUN, "--data", "{unsorted}", "--out", "{out}"], "rgb.txt:{rgb_line}"),
    ([*RUN, "--data", "{gt_token}", "--out", "{out}"], "groundtruth.txt:{gt_line}"),
    ([*RUN, "--data", "{gt_nan}", "--out", "{out}"], "groundtruth.txt:{gt_line}"),
    ([*DETECTED, "--data", "{kitti_no_calib}", "--out", "{out}"], "{kitti_no_calib}/calib.txt: no such file"),
    ([*DETECTED, "--data", "{euroc_truncated}", "--out", "{out}"],
     "{euroc_truncated}/cam0/data.csv:3: expected 'timestamp [ns],filename'"),
    ([*DETECTED, "--data", "{fisheye_5}", "--out", "{out}"],
     "{fisheye_5}/camera.yaml: distortion=[0.1, 0.01, 0.0, 0.0, 0.001]: expected 4 fisheye coefficients"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "data.camera_model=fisheye", "data.distortion=[0.1, 0.2]"],
     "data.distortion=[0.1, 0.2]: expected 4 fisheye coefficients"),
    ([*RUN, "data.camera_model=kannala"], "data.camera_model"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "data.camera_file={cameras_fov_txt}"],
     "cameras_fov.txt:2: camera model 'FOV' is not supported"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "data.camera_file={camchain_no_cam0_yaml}"],
     "camchain_no_cam0.yaml: no cam0"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "data.camera_file={camchain_752_yaml}"],
     "camchain_752.yaml: cam0.resolution: camera is 752x480 but images are 64x48"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "data.camera_file={missing}"], "{missing}: no such file"),
    ([*RUN, "--data", "{scene}", "--out", "{scene}"], "inside the dataset folder"),
    ([*RUN, "--data", "{scene}", "--out", "{root}"], "did not write"),
    ([*RUN, "graph.plugins=sparse_depth"], "graph.plugins"),
    ([*RUN, "graph.sparse_depth.samples=0"], "graph.sparse_depth.samples"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "graph.plugins=[no_such_module:factory]"], "no_such_module:factory"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "graph.plugins=[gps]"], "'gps' is neither a built-in"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "graph.plugins=[position_prior]"], "graph.position_prior.file"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "graph.plugins=[position_prior]",
      "graph.position_prior.file={fixes_bad_txt}"], "fixes_bad.txt:3"),
    ([*RUN, "--data", "{scene}", "--out", "{out}", "graph.plugins=[position_prior]",
      "graph.position_prior.file={fixes_late_txt}"], "fixes_late.txt: no fix within the run's time span"),
    (["synth", "--out", "{scene}", "--frames", "2"], "not empty"),
    (["synth", "--out", "{out}", "--size", "big"], "--size"),
    (["synth", "--out", "{out}", "--size", "0x48"], "--size"),
    (["synth", "--out", "{out}", "--speed", "0.1"], "--speed"),
    (["eval", "{missing}"], "missing"),
    (["eval", "{run_no_info}"], "run_info.json"),
    (["eval", "{run_bad_info}"], "run_info.json"),
    (["eval", "{run_bad_config}"], "config.yaml"),
    (["eval", "{run_killed}"], "never finished"),
    (["eval", "{run_bad_trajectory}"], "trajectory.txt:2"),
    (["ate", "{est_bad_txt}", "{gt_txt}"], "est_bad.txt:2"),
    (["ate", "{est_empty_txt}", "{gt_txt}"], "est_empty.txt: no poses"),
    (["ate", "{est_unsorted_txt}", "{gt_txt}"], "est_unsorted.txt:2: timestamp"),
    (["ate", "{est_nan_txt}", "{gt_txt}"], "est_nan.txt:3"),
    (["ate", "{binary_txt}", "{gt_txt}"], "binary.txt: not a text file"),
    (["ate", "{missing}", "{gt_txt}"], "missing"),
    (["ate", "{gt_txt}", "{gt_txt}", "--align", "affine"], "--align"),
    (["export", "{missing}", "--to", "colmap"], "missing"),
    ([*EXPORT, "--data", "{few_frames}"], "few_frames: 3 frames, but {run_mapped}/trajectory.txt has 6 poses"),
    ([*EXPORT, "--data", "{lost_frame}"], "{lost_png}: cannot read image"),
    ([*EXPORT, "--data", "{gt_token}"], "groundtruth.txt:"),
    ([*EXPORT, "--resolution", "full"], "--resolution"),
    (["view", "{missing}"], "missing: no such run directory"),
    (["view", "{run_no_info}"], "recording.rrd: no recording"),
    (["view", "{missing}", "--port", "8081"], "--port are for --web"),
    (["view", "{missing}", "--web", "--port", "70000"], "--port expects 0..65535"),
    (["view", "{missing}", "--web"], "missing: no such run directory"),
    (["view", "{run_killed}", "--web"], "never finished"),
    (["view", "{run_bad_trajectory}", "--web"], "trajectory.txt:2"),
    (["info", "--data", "{missing}"], "missing"),
]
if HAVE_ROSBAGS:
    CASES += [([*DETECTED, "--data", "{bag}", "--out", "{out}", "--topic", "/camera/image_raw"],
               "{bag}: no topic /camera/image_raw (data.topic)")]
if not torch.cuda.is_available():
    CASES += [([*RUN, "--data", "{scene}", "--device", "cuda"], "--device cuda"),
              ([*RUN, "--data", "{scene}", "mapping.backend=gsplat"], "mapping.backend=gsplat")]


# invalid config values, one section after another: (overrides, the key the message must name); each is refused
# when the config is loaded, before the run folder is claimed
ODOMETRY = "graph.plugins=[plugin_fixtures:odometry]"     # a plug-in from outside, settings of its own
VALUE_CASES = [
    (["seed=1.5"], "seed"),
    (["device=tpu"], "device"),
    (["data.kind=kinect"], "data.kind"),
    (["data.pixels=0"], "data.pixels"),
    (["data.size=[320]"], "data.size"),
    (["data.size=[0, 240]"], "data.size"),
    (["data.intrinsics=[500, 500, 160]"], "data.intrinsics"),
    (["data.intrinsics=[0, 500, 160, 120]"], "data.intrinsics"),
    (["data.distortion=[0.1, 0.2, 0.3]"], "data.distortion"),
    (["data.depth_scale=0"], "data.depth_scale"),
    (["data.frames='a:b'"], "data.frames"),
    (["tracking.fixed_keyframes=3"], "tracking.fixed_keyframes=3: must be <= 2"),
    (["tracking.window=2"], "tracking.fixed_keyframes=2: must be < tracking.window (2)"),
    (["tracking.stride=0"], "tracking.stride"),
    (["tracking.warmup=1"], "tracking.warmup"),
    (["tracking.mode=bundle"], "tracking.mode"),
    (["tracking.nonkeyframes=skip"], "tracking.nonkeyframes"),
    (["tracking.warmup_init=random"], "tracking.warmup_init"),
    (["tracking.flow_preset=ultra"], "tracking.flow_preset"),
    (["tracking.flow_levels=7"], "tracking.flow_levels"),
    (["tracking.flow_iters=0"], "tracking.flow_iters"),
    (["tracking.min_confidence=1.5"], "tracking.min_confidence"),
    (["tracking.robust=0"], "tracking.robust"),
    (["tracking.motion_threshold=-1"], "tracking.motion_threshold"),
    (["tracking.trajectory_max_diff=0"], "tracking.trajectory_max_diff"),
    (["tracking.consistency_neighbours=[1, x]"], "tracking.consistency_neighbours"),
    (["tracking.source=file"], "tracking.trajectory_file"),
    (["mono.output=inverse"], "mono.output"),
    (["mono.png_scale=0"], "mono.png_scale"),
    (["mono.kind=files"], "mono.path"),
    (["mono.kind=dpt"], "mono.weights"),
    (["mono.simulated.warp_cells=0"], "mono.simulated.warp_cells"),
    (["mono.simulated.scale_range=[5, 0.2]"], "mono.simulated.scale_range"),
    (["fusion.weights=equal"], "fusion.weights"),
    (["fusion.prior_align=none"], "fusion.prior_align"),
    (["fusion.eta=0"], "fusion.eta"),
    (["fusion.mode=mono"], "mono.kind"),
    (["mapping.sh_degree=4"], "mapping.sh_degree"),
    (["mapping.downsample=0"], "mapping.downsample"),
    (["mapping.init_opacity=1.5"], "mapping.init_opacity"),
    (["mapping.explained_iters_fraction=2"], "mapping.explained_iters_fraction"),
    (["backend.window=1"], "backend.window"),
    (["backend.loop_window=1"], "backend.loop_window"),
    (["backend.min_gain=2"], "backend.min_gain"),
    (["backend.every=0"], "backend.every"),
    (["graph.sparse_depth.sigma=0"], "graph.sparse_depth.sigma"),
    (["graph.position_prior.max_gap=-1"], "graph.position_prior.max_gap"),
    (["graph.wheel.radius=0.3"], "graph.wheel"),
    ([ODOMETRY, "graph.odometry.sigma=0"], "graph.odometry.sigma"),
    ([ODOMETRY, "graph.odometry.mode=1d"], "graph.odometry.mode"),
    ([ODOMETRY, "graph.odometry.gain=2"], "graph.odometry.gain"),
    (["graph.odometry.sigma=0.2"], "graph.odometry"),
    (["pipeline.mode=parallel"], "pipeline.mode"),
    (["refine.poses=sometimes"], "refine.poses"),
    (["refine.budget_s=0"], "refine.budget_s"),
    (["viz.image_stride=0"], "viz.image_stride"),
    (["eval.align=affine"], "eval.align"),
    (["eval.lpips_net=resnet"], "eval.lpips_net"),
    (["eval.mesh_samples=0"], "eval.mesh_samples"),
]


def _status(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:                                     # argparse's own usage errors
        return exc.code


@pytest.mark.parametrize("argv, names", CASES, ids=[" ".join(a[:1] + a[-1:]) for a, _ in CASES])
def test_a_user_error_is_one_line_with_status_2(files, tmp_path, capfd, monkeypatch, argv, names):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))     # no RAFT weights cached: nothing to find
    values = {**{k: str(v) for k, v in files.items()}, "out": str(tmp_path / "out")}
    status = _status([a.format(**values) for a in argv])
    err = capfd.readouterr().err.strip()
    assert status == 2, err
    assert "Traceback" not in err and len(err.splitlines()) <= 2, err     # argparse adds its usage line
    assert names.format(**values) in err.splitlines()[-1], err


@pytest.mark.parametrize("overrides, names", VALUE_CASES, ids=[" ".join(o) for o, _ in VALUE_CASES])
def test_an_invalid_value_is_refused_before_the_run_folder_is_claimed(files, tmp_path, capfd, overrides, names):
    out = tmp_path / "out"
    status = _status([*RUN, "--data", str(files["scene"]), "--out", str(out), *overrides])
    err = capfd.readouterr().err.strip()
    assert status == 2, err
    assert err.startswith("fgslam run: error: ") and "\n" not in err, err
    assert names in err, err
    assert not out.exists()


def test_the_tables_are_large_enough():
    assert len(CASES) >= 25 and len(VALUE_CASES) >= 40
    assert {o[-1].split(".")[0] for o, _ in VALUE_CASES if "." in o[-1].split("=")[0]} >= {
        "data", "tracking", "mono", "fusion", "mapping", "backend", "graph", "pipeline", "refine", "viz", "eval"}


def test_a_run_that_failed_in_set_up_leaves_its_folder_free_for_the_next(files, tmp_path, capfd):
    out = tmp_path / "out"
    assert main([*RUN, "--data", str(files["scene"]), "--out", str(out), "graph.plugins=[position_prior]",
                 f"graph.position_prior.file={files['fixes_late_txt']}"]) == 2
    info = yaml.safe_load((out / "run_info.json").read_text())
    assert info["status"] == "failed" and info["stopped_at"] == "set-up" and "fixes_late.txt" in info["error"]
    assert main([*RUN, "--data", str(files["scene"]), "--out", str(out), "--tracking-only",
                 "tracking.warmup=3"]) == 0
