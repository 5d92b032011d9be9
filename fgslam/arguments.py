"""The command lines of fgslam: the parser, and what a parsed `run` or `synth` command means.

`fgslam.cli` dispatches the parsed command; `fgslam batch` writes each run of a sweep as a `fgslam run`
command line and reads it back here, so a batch run is exactly the run that command line gives.
"""
from __future__ import annotations

import argparse
import functools
import typing
from pathlib import Path

from fgslam import package_version
from fgslam.console import NORMAL, QUIET, VERBOSE, progress_enabled
from fgslam.data.settings import DatasetKind
from fgslam.errors import UsageError

WEB_HOST, WEB_PORT = "127.0.0.1", 8080


def _verbosity_flags() -> argparse.ArgumentParser:
    """-q / -v, shared by every subcommand."""
    flags = argparse.ArgumentParser(add_help=False)
    group = flags.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_const", dest="verbosity", const=QUIET, default=NORMAL,
                       help="no progress bars: warnings and results only")
    group.add_argument("-v", "--verbose", action="store_const", dest="verbosity", const=VERBOSE,
                       help="each stage's time and detail too (run.log always has them)")
    return flags


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="dataset config: a packaged name (tum, replica, scannet, folder, "
                   "synthetic) or a YAML path; base only if omitted")
    p.add_argument("--data", default=None, help="dataset folder, video or bag (overrides data.path)")
    p.add_argument("--topic", default=None, help="image topic of a bag (overrides data.topic)")
    p.add_argument("--out", default=None, help="run directory, new or empty (default runs/<dataset>-<time>)")
    p.add_argument("--overwrite", action="store_true", help="--out may hold an earlier run: it is replaced whole")
    p.add_argument("--frames", default=None, help="frame selection A:B[:S]")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None)
    p.add_argument("--tracking-only", action="store_true", help="disable mapping: trajectory and metrics only")
    p.add_argument("--realtime", action="store_true", help="frames at their timestamps' pace; those tracking falls "
                   "behind are dropped and listed in run_info.json (pipeline.realtime=true)")
    p.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. tracking.flow=spynet), before or "
                   "after the flags")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fgslam", description=(
        "ConfidentSplat: RGB-only 3D Gaussian Splatting SLAM around a GTSAM factor graph."))
    parser.add_argument("--version", action="version", version=f"fgslam {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    flags = _verbosity_flags()
    add = functools.partial(sub.add_parser, parents=[flags])

    _add_run_args(add("run", help="run SLAM on a dataset and evaluate it"))

    p = add("batch", help="a sweep (datasets x configs x override grids x repeats) as Ray tasks, with a results table")
    p.add_argument("spec", help="sweep spec YAML (bench/specs/ has examples)")
    p.add_argument("--address", default=None, help="join this Ray cluster (e.g. HEAD:6379 or auto); default: a "
                   "local Ray on this machine")
    p.add_argument("--out", default=None, help="sweep folder (default: the spec's `out`, else runs/<spec name>)")
    p.add_argument("--max-parallel", type=int, default=None, help="at most N runs at once (default: as many "
                   "as the CPUs hold, num_cpus each)")
    p.add_argument("--num-cpus", type=int, default=None, help="local Ray: CPUs it may use (default all)")
    p.add_argument("--table-only", action="store_true", help="rebuild results.csv and results.md from the run "
                   "directories; run nothing")

    p = add("eval", help="recompute metrics.json and report.md of a run directory")
    p.add_argument("run_dir")

    p = add("refine", help="train a finished run's map again at the camera's resolution, poses too, into RUN/refined")
    p.add_argument("run_dir")
    p.add_argument("--resolution", choices=["native", "run"], default=None,
                   help="native: the camera's own images (default refine.resolution) | run: the run's resolution")
    p.add_argument("--poses", choices=["fixed", "refine"], default=None,
                   help="refine: the views' poses follow the colour loss too (default refine.poses)")
    p.add_argument("--views", choices=["keyframes", "all"], default=None,
                   help="keyframes, or every frame but the held-out ones (default refine.views)")
    p.add_argument("--iterations", type=int, default=None,
                   help="steps in all (default: refine.iterations_per_view x the views)")
    p.add_argument("--budget", type=float, default=None, help="seconds of steps at most (default refine.budget_s)")
    p.add_argument("--out", default=None, help="the refined run's folder (default RUN/refined)")
    p.add_argument("--overwrite", action="store_true", help="--out may hold an earlier refinement: it is replaced")

    p = add("demo", help="generate the synthetic scene and run the full pipeline on it")
    p.add_argument("--out", default=None)
    p.add_argument("--overwrite", action="store_true", help="replace an earlier demo run in --out")

    p = add("synth", help="render the procedural synthetic scene (TUM layout)")
    p.add_argument("--out", required=True)
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--size", default="320x240", help="WxH")
    p.add_argument("--loop", action="store_true", help="camera path returns to its start")
    p.add_argument("--laps", type=int, default=None, help="K full laps of the loop path in the N frames")
    p.add_argument("--path", choices=["orbit", "corridor", "street"], default="orbit",
                   help="orbit: the room; corridor / street: walking / driving forward (fgslam/data/synth_forward.py)")
    p.add_argument("--speed", type=float, default=None,
                   help="corridor / street: metres per frame (default 0.05 / 0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--focal", type=float, default=0.8125,
                   help="focal length as a fraction of the width (another camera: 0.55 wide, 1.2 narrow)")

    p = add("export", help="write a run's poses, frames and map as a COLMAP model (binary and text) or nerfstudio "
            "transforms.json", usage="%(prog)s RUN --to {colmap,nerfstudio} [options]")
    p.add_argument("run_dir", metavar="RUN")
    p.add_argument("--to", required=True, choices=["colmap", "nerfstudio"])
    p.add_argument("--out", default=None, help="output folder (default RUN/export-<format>)")
    p.add_argument("--data", default=None, help="the dataset's folder, when it is no longer at the run's data.path")
    p.add_argument("--resolution", choices=["run", "native"], default="run",
                   help="run: the frames as the run saw them (default) | native: the camera's own image size")
    p.add_argument("--centre-principal-point", action="store_true",
                   help="crop the frames so the principal point is the image centre, for readers that ignore "
                   "cx, cy (the original 3DGS code); the frames lose a strip on one side")

    p = add("view", help="look at a run: its recording.rrd in rerun's viewer, or (--web) the run in a browser")
    p.add_argument("run_dir")
    p.add_argument("--web", action="store_true", help="serve the map as Gaussian splats, the trajectory and the "
                   "keyframes' frustums with their frames to a browser (viser), until Ctrl-C")
    p.add_argument("--host", default=None, help=f"--web: the address to serve on (default {WEB_HOST}: this machine "
                   "only; 0.0.0.0: every network interface)")
    p.add_argument("--port", type=int, default=None, help=f"--web: the port (default {WEB_PORT}; the next free one "
                   "if it is taken; 0: any free one)")

    p = add("info", help="print the version, the weights found and (with --data) a dataset summary as JSON")
    p.add_argument("--data", default=None)
    p.add_argument("--dataset", default=None, choices=typing.get_args(DatasetKind),
                   help="dataset kind (auto-detected when omitted)")
    p.add_argument("--config", default=None)
    p.add_argument("overrides", nargs="*")

    p = add("ate", help="absolute trajectory error of EST against GT (TUM files) as JSON")
    p.add_argument("est")
    p.add_argument("gt")
    p.add_argument("--align", choices=["sim3", "se3", "none"], default="sim3")
    return parser


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size expects WxH (e.g. 320x240), got '{text}'") from None
    if w <= 0 or h <= 0:
        raise UsageError(f"--size expects a positive WxH, got '{text}'")
    return w, h


def synth_from_cli(args) -> Path:
    """`fgslam synth`: the orbit room or a forward path, as the flags select, into a new or empty folder."""
    from fgslam.data.synth import generate
    from fgslam.data.synth_forward import generate_forward
    from fgslam.rundir import new_folder
    new_folder(args.out, "fgslam synth")
    if args.path == "orbit":
        if args.speed is not None:
            raise UsageError("--speed is for --path corridor | street")
        out = generate(args.out, frames=args.frames, size=_parse_size(args.size), loop=args.loop, seed=args.seed,
                       laps=args.laps, progress=progress_of(args), focal=args.focal)
    else:
        if args.loop or args.laps is not None:
            raise UsageError("--loop and --laps are for --path orbit")
        out = generate_forward(args.out, args.path, frames=args.frames, speed=args.speed, size=_parse_size(args.size),
                               seed=args.seed, progress=progress_of(args), focal=args.focal)
    return out


def web_address(args) -> tuple[str, int] | None:
    """`fgslam view`'s (host, port) to serve on with --web; None without it."""
    if not args.web:
        if args.host is not None or args.port is not None:
            raise UsageError("--host and --port are for --web")
        return None
    port = WEB_PORT if args.port is None else args.port
    if not 0 <= port <= 65535:
        raise UsageError(f"--port expects 0..65535, got {port}")
    return args.host or WEB_HOST, port


def config_from_cli(args) -> dict:
    """The config of `fgslam run`: --config, then the key=value overrides, then --data, --out, --frames, --topic,
    --device, --realtime."""
    from fgslam.config import load_config
    overrides = list(args.overrides)
    if args.data is not None:
        overrides.append(f"data.path={args.data}")
    if args.out is not None:
        overrides.append(f"out={args.out}")
    if args.frames is not None:
        overrides.append(f"data.frames='{args.frames}'")
    if args.topic is not None:
        overrides.append(f"data.topic='{args.topic}'")
    if args.device is not None:
        overrides.append(f"device={args.device}")
    if args.realtime:
        overrides.append("pipeline.realtime=true")
    return load_config(args.config, overrides)


def progress_of(args) -> bool:
    return progress_enabled(args.verbosity > QUIET)


def run_from_cli(args) -> Path:
    import torch

    from fgslam.pipeline import run
    from fgslam.settings import settings_from
    from mapping.config import MapperConfig
    cfg = config_from_cli(args)
    if cfg["device"] == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda was asked for but torch has no CUDA device")
    mapping = settings_from(cfg["mapping"], MapperConfig, "mapping")
    if mapping.backend == "gsplat" and mapping.enabled and not args.tracking_only:
        from mapping.rasterize import gsplat_unavailable_reason
        reason = gsplat_unavailable_reason()
        if reason is not None:
            raise UsageError(f"mapping.backend=gsplat: {reason}")
    return run(cfg, tracking_only=args.tracking_only, progress=progress_of(args),
               overwrite=getattr(args, "overwrite", False))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse `argv`; `key=value` overrides may come before, between or after the flags (argparse alone
    takes a positional list in one piece, so later ones come back as unrecognised and are added here)."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    overrides = [text for text in extra if "=" in text and not text.startswith("-")]
    unknown = [text for text in extra if text not in overrides]
    if unknown or (overrides and not hasattr(args, "overrides")):
        parser.error(f"unrecognized arguments: {' '.join(unknown or overrides)}")
    if overrides:
        args.overrides = list(args.overrides) + overrides
    return args
