"""Side-by-side comparison on the same frames: fgslam's frontend (each flow backend), its SLAM trajectory
(`fgslam run --tracking-only`: frontend, loop closure and global BA), the full pipeline (`--full`), COLMAP
through pycolmap, and the static baseline (a camera that never moves).

    .venv/bin/python -m bench.peers --data PATH [--frames A:B] [--full] [--json] [--only M1,M2]
                                    [--config CFG] [k=v ...]

Methods: `static`, `fgslam-dis`, `fgslam-spynet`, `fgslam-raft` (frontend only), `fgslam-slam` (the configured
flow), `fgslam-full` (with `--full`), `colmap`, `colmap-forward` (image folders: COLMAP whose initial pair may
be a forward step, see `FORWARD_INIT`), `colmap-selfcal` (COLMAP as a user without a calibration runs it: its
own focal length guess, refined with a radial coefficient; `--only` selects it, beside fgslam's rows run with
`data.intrinsics=auto`).
Overrides are config keys as on the CLI (e.g. data.size=null) and apply to every method.

Every method runs in its own child process (this module with `--worker`), so its wall time and peak
memory are its own: peak memory is the child's maximum resident set size from `os.wait4`, which includes
the interpreter and fgslam's imports (the `static` row shows that floor). Wall time is measured in the
child from opening the dataset to having the poses (imports and weight checks excluded). The parent then
scores every method the same way on the frames it posed: ATE RMSE after Sim(3) alignment, rotation RMSE,
and the ATE of a motionless camera over those same frames (`ate_static_m`, the floor to clear there).

COLMAP sees the images fgslam sees: the dataset's preprocessed frames (undistorted, resized and
cropped to `data.size`), but never rolling-shutter rectified (`data.rolling_shutter` applies to the
fgslam rows only, whose timed run includes the rate pass), written as PNG to a temporary folder, one
PINHOLE camera whose intrinsics are the dataset's and stay fixed (SIFT features, sequential matching,
incremental mapping). Its largest model is scored; frames it did not register count as missing.
With its defaults COLMAP rejects every initial pair of a camera driving forward (the KITTI snippet: no
model), so for image folders, the footage that drives or walks into the scene, a second row relaxes its
initial-pair checks (`FORWARD_INIT`).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np

FLOWS = ("dis", "spynet", "raft")
METHODS = ("static", *(f"fgslam-{flow}" for flow in FLOWS), "fgslam-slam", "fgslam-full", "colmap", "colmap-forward",
           "colmap-selfcal")
FORWARD_INIT = {"init_max_forward_motion": 1.0, "init_min_tri_angle": 4.0}
"""COLMAP mapper options of `colmap-forward`: accept an initial pair whose motion is along the viewing direction
(default 0.95) with a triangulation angle of 4 degrees (default 16, which a forward step rarely reaches)."""
JSON_KEYS = ("method", "registered", "frames", "ate_rmse_m", "are_rmse_deg", "wall_s", "peak_mb")
MIN_POSES_FOR_SIM3 = 3


class Unavailable(RuntimeError):
    """A method that cannot run here (missing weights or package): its row says why instead."""


@dataclass
class Estimate:
    """What a method produced: poses `T_wc` (N, 4, 4) for the frames it posed (by timestamp)."""

    timestamps: np.ndarray
    poses: np.ndarray
    note: str = ""


@dataclass
class Row:
    method: str
    registered: int
    frames: int
    ate_rmse_m: float | None
    are_rmse_deg: float | None
    wall_s: float | None
    peak_mb: float | None
    ate_static_m: float | None = None
    note: str = ""


# ---------------------------------------------------------------------------------------------- config

def resolve_config(data: str, config: str | None, frames: str | None, overrides: list[str]) -> dict:
    """base.yaml + the dataset kind's config (or `config`) + `--frames` + overrides, with data.path set."""
    from fgslam.config import CONFIG_DIR, load_config
    from fgslam.data import detect_kind

    if config is None:
        kind_config = CONFIG_DIR / f"{detect_kind(Path(data).expanduser())}.yaml"
        config = str(kind_config) if kind_config.is_file() else None
    extra = [f"data.path={data}"] + ([f"data.frames='{frames}'"] if frames is not None else [])
    return load_config(config, extra + list(overrides))


def open_from_config(cfg: dict, rectify: bool = False):
    """The dataset as every method sees it; `rectify`: rolling-shutter rectified as the fgslam rows track it.
    (Imports `fgslam.data` alone: the peak memory of the static and COLMAP rows counts every import.)"""
    from fgslam.data import dataset_from_config

    return dataset_from_config(cfg, rectify=rectify)


# ---------------------------------------------------------------------------------------------- methods
# Each `prepare_*` does the untimed part (imports, availability checks) and returns the timed run.

def prepare_static(cfg: dict, scratch: Path) -> Callable[[], Estimate]:
    def run() -> Estimate:
        stamps = np.asarray(open_from_config(cfg).timestamps, dtype=np.float64)
        return Estimate(stamps, np.repeat(np.eye(4)[None], len(stamps), axis=0))
    return run


def prepare_tracking(cfg: dict, scratch: Path, flow: str) -> Callable[[], Estimate]:
    from fgslam.flow import make_flow_from_config
    from fgslam.pipeline import seed_everything
    from fgslam.session import stream
    from fgslam.session.frontend import frontend_only
    from fgslam.tracking.settings import TrackerSettings

    tracking = {**cfg["tracking"], "flow": flow}
    try:
        make_flow_from_config(TrackerSettings.from_config(tracking), device=cfg["device"])
    except FileNotFoundError as err:
        raise Unavailable(str(err)) from None

    def run() -> Estimate:
        seed_everything(cfg["seed"])
        dataset = open_from_config({**cfg, "tracking": tracking}, rectify=True)
        result = stream(frontend_only({**cfg, "tracking": tracking}), dataset).result
        return Estimate(result.timestamps, result.poses, f"{len(result.keyframe_indices)} keyframes")
    return run


def prepare_full(cfg: dict, scratch: Path, tracking_only: bool = False) -> Callable[[], Estimate]:
    """`fgslam run` end to end (mapping, exports and evaluation included; with `tracking_only`, as
    `--tracking-only`: no mapping), rerun logging off."""
    from fgslam.config import merge
    from fgslam.pipeline import run as run_pipeline
    from fgslam.rundir import RunDir

    run_cfg = merge(cfg, {"out": str(scratch / "run"), "viz": {"rerun": "off"}}, "bench/peers.py")

    def run() -> Estimate:
        run_dir = run_pipeline(run_cfg, tracking_only=tracking_only, progress=False)
        stamps, poses = RunDir(run_dir).read_trajectory()
        mapping = "no mapping" if tracking_only else f"mapping {cfg['mapping']['backend']}"
        return Estimate(stamps, poses, f"flow {cfg['tracking']['flow']}, {mapping}")
    return run


def prepare_colmap(cfg: dict, scratch: Path, mapper_options: dict | None = None,
                   self_calibrate: bool = False) -> Callable[[], Estimate]:
    """COLMAP on the preprocessed frames; `self_calibrate`: as a user without a calibration runs it (see
    `run_colmap`), with `FORWARD_INIT` on image folders (without it there is no model of forward footage)."""
    if self_calibrate and cfg["data"]["kind"] == "folder":
        mapper_options = {**FORWARD_INIT, **(mapper_options or {})}
    try:
        import pycolmap
    except ImportError:
        raise Unavailable("pycolmap is not installed (`make bench` installs the bench extra)") from None

    def run() -> Estimate:
        dataset = open_from_config(cfg)
        stamps = write_images(dataset, scratch / "images")
        models = run_colmap(pycolmap, scratch, None if self_calibrate else dataset.camera, cfg["seed"],
                            mapper_options or {})
        if not models:
            return Estimate(np.zeros(0), np.zeros((0, 4, 4)), "no model")
        largest = max(models, key=lambda m: m.num_reg_images())
        names, poses = colmap_poses(largest)
        note = f"largest of {len(models)} model(s)"
        if self_calibrate:
            camera = next(iter(largest.cameras.values()))
            note += f", f = {camera.params[0]:.1f} px, k1 = {camera.params[3]:.3f}"
        return Estimate(np.array([stamps[n] for n in names]), poses, note)
    return run


def write_images(dataset, folder: Path) -> dict[str, float]:
    """The preprocessed frames as 8-bit PNG (what fgslam tracks); returns name -> timestamp."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    stamps = {}
    for i in range(len(dataset)):
        frame = dataset[i]
        name = f"{i:06d}.png"
        rgb8 = np.clip(np.rint(frame.image * 255.0), 0, 255).astype(np.uint8)
        if not cv2.imwrite(str(folder / name), cv2.cvtColor(rgb8, cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write {folder / name}")
        stamps[name] = float(frame.timestamp)
    return stamps


def run_colmap(pycolmap, scratch: Path, camera, seed: int, mapper_options: dict) -> list:
    """SIFT extraction, sequential matching and incremental mapping with one camera: fixed PINHOLE
    intrinsics of `camera`, or with `camera` None what an uncalibrated user gets, a SIMPLE_RADIAL camera
    whose focal length COLMAP guesses (1.2x the longest side without EXIF) and refines with its radial
    coefficient (its defaults); `mapper_options` set attributes of the incremental mapper's options."""
    database, images, sparse = scratch / "database.db", scratch / "images", scratch / "sparse"
    sparse.mkdir(parents=True, exist_ok=True)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE" if camera is not None else "SIMPLE_RADIAL"
    if camera is not None:
        from fgslam.export.frames import pixel_corner_intrinsics  # COLMAP's pixel centres are at +0.5
        reader.camera_params = ",".join(f"{v:.6f}" for v in pixel_corner_intrinsics(camera))
    pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              device=pycolmap.Device.cpu)
    pycolmap.match_sequential(database, device=pycolmap.Device.cpu)
    options = colmap_options(pycolmap, camera is None, seed, mapper_options)
    return list(pycolmap.incremental_mapping(database, images, sparse, options).values())


def colmap_options(pycolmap, self_calibrate: bool, seed: int, mapper_options: dict):
    """The incremental pipeline's options: the intrinsics fixed, or refined (focal length and the radial
    coefficient, COLMAP's defaults; the principal point stays, as COLMAP keeps it by default)."""
    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_focal_length = self_calibrate
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = self_calibrate
    options.mapper.abs_pose_refine_focal_length = self_calibrate
    options.mapper.abs_pose_refine_extra_params = self_calibrate
    options.random_seed = int(seed)
    for name, value in mapper_options.items():
        setattr(options.mapper, name, value)
    return options


def colmap_poses(reconstruction) -> tuple[list[str], np.ndarray]:
    """Image names and `T_wc` (N, 4, 4) of the registered images, sorted by name (COLMAP stores
    `cam_from_world`, the inverse)."""
    names, poses = [], []
    for image in sorted(reconstruction.images.values(), key=lambda im: im.name):
        if image.has_pose:
            names.append(image.name)
            poses.append(cam_from_world_to_T_wc(image.cam_from_world().matrix()))
    return names, np.array(poses).reshape(-1, 4, 4)


def cam_from_world_to_T_wc(cam_from_world: np.ndarray) -> np.ndarray:
    """Invert a 3x4 `[R | t]` world-to-camera transform into a 4x4 camera-to-world pose."""
    rotation, translation = cam_from_world[:3, :3], cam_from_world[:3, 3]
    pose = np.eye(4)
    pose[:3, :3] = rotation.T
    pose[:3, 3] = -rotation.T @ translation
    return pose


PREPARE: dict[str, Callable[..., Callable[[], Estimate]]] = {
    "static": prepare_static,
    **{f"fgslam-{flow}": partial(prepare_tracking, flow=flow) for flow in FLOWS},
    "fgslam-slam": partial(prepare_full, tracking_only=True),
    "fgslam-full": prepare_full,
    "colmap": prepare_colmap,
    "colmap-forward": partial(prepare_colmap, mapper_options=FORWARD_INIT),
    "colmap-selfcal": partial(prepare_colmap, self_calibrate=True),
}


# ---------------------------------------------------------------------------------------------- worker

def worker(method: str, cfg: dict, result_dir: Path) -> None:
    """Child side: run `method`, write `result.json` (wall time, note) and `trajectory.txt` (its poses)."""
    from fgslam.data import write_tum_trajectory

    scratch = result_dir / "scratch"
    scratch.mkdir(parents=True, exist_ok=True)
    try:
        timed = PREPARE[method](cfg, scratch)
    except Unavailable as why:
        (result_dir / "result.json").write_text(json.dumps({"wall_s": None, "note": f"skipped: {why}"}))
        return
    start = time.perf_counter()
    estimate = timed()
    wall = time.perf_counter() - start
    if len(estimate.timestamps):
        write_tum_trajectory(result_dir / "trajectory.txt", estimate.timestamps, estimate.poses)
    (result_dir / "result.json").write_text(json.dumps({"wall_s": wall, "note": estimate.note}))


def run_child(method: str, worker_args: list[str], result_dir: Path,
              max_wall: float | None = None) -> tuple[int, float, bool]:
    """Run the worker for `method` in a child process, killed after `max_wall` s if given.

    Returns its exit code (negative: the signal that ended it), its peak RSS in MB (from wait4) and
    whether it was stopped for running too long."""
    # `-m`, as the parent runs: from the repository root (the child inherits its working directory)
    command = [sys.executable, "-m", "bench.peers", "--worker", method,
               "--result-dir", str(result_dir), *worker_args]
    # The child's stdout goes to file descriptor 2 (stderr), so that with --json our last stdout line
    # stays the JSON (the descriptor, not sys.stderr, which may be a capture object without one).
    proc = subprocess.Popen(command, stdout=2)
    deadline = None if max_wall is None else time.monotonic() + max_wall
    stopped = False
    while True:
        pid, status, usage = os.wait4(proc.pid, 0 if deadline is None else os.WNOHANG)
        if pid:
            break
        if time.monotonic() > deadline:
            proc.kill()
            stopped, deadline = True, None
        else:
            time.sleep(0.5)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss / 1024.0, stopped  # Linux reports ru_maxrss in KiB


def failure_note(code: int, stopped: bool, max_wall: float | None) -> str:
    if stopped:
        return f"stopped after {max_wall:.0f} s (--max-wall)"
    if code < 0:
        return f"failed: killed by signal {-code}"
    return f"failed: worker exit code {code} (its error is on stderr above)"


# ---------------------------------------------------------------------------------------------- scoring

def score(method: str, estimate: Estimate | None, gt: tuple[np.ndarray, np.ndarray] | None, frames: int,
          wall_s: float | None, peak_mb: float | None, max_diff: float, note: str = "") -> Row:
    """One table row: ATE/ARE (Sim(3)) over the frames the method posed that have GT."""
    from fgslam.eval.trajectory import ate

    registered = 0 if estimate is None else len(estimate.timestamps)
    notes = [n for n in (note, estimate.note if estimate else "") if n]
    stats = None
    if estimate is None and wall_s is None:
        pass  # it did not run (skipped): its note says why
    elif gt is None:
        notes.append("no ground truth")
    elif registered < MIN_POSES_FOR_SIM3:
        notes.append(f"ATE needs >= {MIN_POSES_FOR_SIM3} poses")
    else:
        stats = ate((estimate.timestamps, estimate.poses), gt, align="sim3", max_diff=max_diff)
    return Row(method, registered, frames,
               None if stats is None else stats["ate_rmse_m"], None if stats is None else stats["are_rmse_deg"],
               wall_s, peak_mb, None if stats is None else stats["ate_static_m"], "; ".join(notes))


def read_result(result_dir: Path) -> tuple[Estimate | None, float | None, str]:
    """What the worker left: its estimate (None if it posed nothing), wall time and note."""
    from fgslam.data import read_tum_trajectory

    result = json.loads((result_dir / "result.json").read_text())
    trajectory = result_dir / "trajectory.txt"
    estimate = Estimate(*read_tum_trajectory(trajectory)) if trajectory.is_file() else None
    return estimate, result["wall_s"], result["note"]


def ground_truth(dataset) -> tuple[np.ndarray, np.ndarray] | None:
    """GT `(timestamps, poses)` of the frames that have a GT pose, or None."""
    poses = dataset.gt_poses()
    if poses is None:
        return None
    valid = np.isfinite(poses).all(axis=(1, 2))
    return np.asarray(dataset.timestamps, dtype=np.float64)[valid], poses[valid]


def format_table(rows: list[Row]) -> str:
    """A Markdown table (cm and degrees; `-` where a value is not defined)."""
    def num(value, scale=1.0, digits=2):
        return "-" if value is None else f"{value * scale:.{digits}f}"
    lines = ["| method | posed / frames | ATE RMSE (cm) | static ATE on those frames (cm) | ARE RMSE (deg) "
             "| wall (s) | peak RSS (MB) | note |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r.method} | {r.registered} / {r.frames} | {num(r.ate_rmse_m, 100)} "
                     f"| {num(r.ate_static_m, 100)} | {num(r.are_rmse_deg)} | {num(r.wall_s, digits=1)} "
                     f"| {num(r.peak_mb, digits=0)} | {r.note} |")
    return "\n".join(lines)


def json_line(rows: list[Row]) -> str:
    """`{"rows": [...]}`: the issue's keys first, then `ate_static_m` and `note`."""
    return json.dumps({"rows": [asdict(r) for r in rows]})


# ---------------------------------------------------------------------------------------------- main

def selected_methods(only: str | None, full: bool, kind: str = "tum") -> list[str]:
    """`--only`'s methods, or by default all but `fgslam-full` (unless `full`), `colmap-forward` (unless the
    dataset `kind` is an image folder or video) and `colmap-selfcal`."""
    if only is None:
        return [m for m in METHODS if (m != "fgslam-full" or full) and (m != "colmap-forward" or kind == "folder")
                and m != "colmap-selfcal"]
    names = [n.strip() for n in only.split(",") if n.strip()]
    unknown = sorted(set(names) - set(METHODS))
    if unknown or not names:
        raise SystemExit(f"--only {only!r}: unknown method(s) {unknown}; expected a comma list of {', '.join(METHODS)}")
    return names


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", default=None, help="'A:B[:S]' frame selection (data.frames)")
    parser.add_argument("--config", default=None, help="dataset config; default configs/<kind>.yaml")
    parser.add_argument("--full", action="store_true", help="also run the full pipeline (fgslam-full)")
    parser.add_argument("--only", default=None, help=f"comma list of methods ({', '.join(METHODS)})")
    parser.add_argument("--keep", default=None,
                        help="folder to keep each method's trajectory.txt and work files in (default: a temp folder)")
    parser.add_argument("--max-wall", type=float, default=None,
                        help="seconds after which a method is stopped (its row says so); default: no limit")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--worker", default=None, choices=METHODS, help=argparse.SUPPRESS)
    parser.add_argument("--result-dir", default=None, help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*")
    return parser.parse_args(argv)


def main(argv=None) -> list[Row]:
    from fgslam.data import detect_kind

    args = parse_args(argv)
    cfg = resolve_config(args.data, args.config, args.frames, args.overrides)
    if args.worker is not None:
        worker(args.worker, cfg, Path(args.result_dir))
        return []
    methods = selected_methods(args.only, args.full, cfg["data"]["kind"] or detect_kind(Path(args.data).expanduser()))
    if args.keep and Path(args.keep).is_dir() and any(Path(args.keep).iterdir()):
        raise SystemExit(f"--keep {args.keep}: folder is not empty (it would mix two runs)")
    dataset = open_from_config(cfg)
    gt = ground_truth(dataset)
    worker_args = ["--data", args.data, *(["--frames", args.frames] if args.frames else []),
                   *(["--config", args.config] if args.config else []), *args.overrides]
    rows = []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="fgslam-peers-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        for method in methods:
            print(f"[peers] {method} ...", file=sys.stderr, flush=True)
            result_dir = work / method
            result_dir.mkdir(parents=True, exist_ok=False)
            code, peak_mb, stopped = run_child(method, worker_args, result_dir, args.max_wall)
            if code != 0 or not (result_dir / "result.json").is_file():
                rows.append(Row(method, 0, len(dataset), None, None, None, peak_mb,
                                note=failure_note(code, stopped, args.max_wall)))
                continue
            estimate, wall_s, note = read_result(result_dir)
            rows.append(score(method, estimate, gt, len(dataset), wall_s,
                              None if wall_s is None else peak_mb, cfg["eval"]["max_diff"], note))
    print(f"data: {dataset.name}, {len(dataset)} frames at {dataset.camera.width}x{dataset.camera.height}, "
          f"1-min load average {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, "
          f"on {os.cpu_count()} CPUs")
    print(format_table(rows))
    if args.json:
        print(json_line(rows))
    return rows


if __name__ == "__main__":
    main()
