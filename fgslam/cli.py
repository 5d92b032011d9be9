"""The `fgslam` command line: run, batch, eval, demo, synth, view, export, info, ate.

Each subcommand parses its arguments here and calls one library function, so everything the CLI
does is also available from Python. Errors a user can fix (bad paths, bad keys) print one line and
exit with status 2 instead of a traceback.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from fgslam import package_version
from fgslam.console import NORMAL, QUIET, VERBOSE, configure_console, progress_enabled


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
    p.add_argument("--data", default=None, help="dataset folder (overrides data.path)")
    p.add_argument("--out", default=None, help="run directory (default runs/<dataset>-<time>)")
    p.add_argument("--frames", default=None, help="frame selection A:B[:S]")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None)
    p.add_argument("--tracking-only", action="store_true", help="disable mapping: trajectory and metrics only")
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

    p = add("demo", help="generate the synthetic scene and run the full pipeline on it")
    p.add_argument("--out", default=None)

    p = add("synth", help="render the procedural synthetic scene (TUM layout)")
    p.add_argument("--out", required=True)
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--size", default="320x240", help="WxH")
    p.add_argument("--loop", action="store_true", help="camera path returns to its start")
    p.add_argument("--laps", type=int, default=None, help="K full laps of the loop path in the N frames")
    p.add_argument("--path", choices=["orbit", "corridor", "street"], default="orbit",
                   help="orbit: the room; corridor / street: walking / driving forward (fgslam/synth_forward.py)")
    p.add_argument("--speed", type=float, default=None,
                   help="corridor / street: metres per frame (default 0.05 / 0.5)")
    p.add_argument("--seed", type=int, default=0)

    p = add("export", help="write a run's poses, frames and map as a COLMAP text model or nerfstudio transforms.json")
    p.add_argument("run_dir")
    p.add_argument("--to", required=True, choices=["colmap", "nerfstudio"])
    p.add_argument("--out", default=None, help="output folder (default RUN/export-<format>)")

    p = add("view", help="open a run's recording.rrd in the rerun viewer")
    p.add_argument("run_dir")

    p = add("info", help="print the version, the weights found and (with --data) a dataset summary as JSON")
    p.add_argument("--data", default=None)
    p.add_argument("--dataset", default=None, choices=["tum", "replica", "scannet", "folder"],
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
        raise SystemExit(f"fgslam synth: --size expects WxH (e.g. 320x240), got '{text}'") from None
    return w, h


def synth_from_cli(args) -> Path:
    """`fgslam synth`: the orbit room or a forward path, as the flags select."""
    from fgslam.synth import generate
    from fgslam.synth_forward import generate_forward
    if args.path == "orbit":
        if args.speed is not None:
            raise SystemExit("fgslam synth: --speed is for --path corridor | street")
        out = generate(args.out, frames=args.frames, size=_parse_size(args.size), loop=args.loop, seed=args.seed,
                       laps=args.laps, progress=_progress(args))
    else:
        if args.loop or args.laps is not None:
            raise SystemExit("fgslam synth: --loop and --laps are for --path orbit")
        out = generate_forward(args.out, args.path, frames=args.frames, speed=args.speed, size=_parse_size(args.size),
                               seed=args.seed, progress=_progress(args))
    return out


def _cmd_synth(args) -> None:
    print(f"synthetic scene written to {synth_from_cli(args)}")


def _cmd_info(args) -> None:
    from fgslam import weights
    from fgslam.config import CONFIG_DIR, packaged_configs
    info = {"version": package_version(), "configs": {"folder": str(CONFIG_DIR), "names": packaged_configs()},
            "weights": weights.report()}
    if args.data is not None:
        info["dataset"] = _dataset_summary(args)
    print(json.dumps(info, indent=2))


def _dataset_summary(args) -> dict:
    from fgslam.config import load_config
    from fgslam.data import dataset_from_config, dataset_info
    cfg = load_config(args.config, args.overrides)
    data = cfg["data"]
    data["path"] = args.data
    if not args.config:             # without a config: the dataset's own kind and native size
        data["kind"], data["size"] = None, None
    data["kind"] = args.dataset or data["kind"]
    # the summary (sizes, intrinsics, GT) is the same rectified or not: skip the rolling-shutter rate pass
    return dataset_info(dataset_from_config(cfg, rectify=False))


def _cmd_ate(args) -> None:
    from fgslam.eval.trajectory import ate
    print(json.dumps(ate(args.est, args.gt, align=args.align)))


def config_from_cli(args) -> dict:
    """The config of `fgslam run`: --config, then the key=value overrides, then --data, --out, --frames, --device."""
    from fgslam.config import load_config
    overrides = list(args.overrides)
    if args.data is not None:
        overrides.append(f"data.path={args.data}")
    if args.out is not None:
        overrides.append(f"out={args.out}")
    if args.frames is not None:
        overrides.append(f"data.frames='{args.frames}'")
    if args.device is not None:
        overrides.append(f"device={args.device}")
    return load_config(args.config, overrides)


def _progress(args) -> bool:
    return progress_enabled(args.verbosity > QUIET)


def run_from_cli(args) -> Path:
    import torch

    from fgslam.pipeline import run
    cfg = config_from_cli(args)
    if cfg["device"] == "cuda" and not torch.cuda.is_available():
        raise SystemExit("fgslam run: --device cuda was asked for but torch has no CUDA device")
    return run(cfg, tracking_only=args.tracking_only, progress=_progress(args))


def _cmd_run(args) -> None:
    run_from_cli(args)


def _cmd_batch(args) -> None:
    from fgslam.batch import run_batch
    run_batch(args.spec, out=args.out, address=args.address, max_parallel=args.max_parallel, num_cpus=args.num_cpus,
              table_only=args.table_only, progress=_progress(args))


def _cmd_eval(args) -> None:
    from fgslam.console import result, run_log
    from fgslam.evaluate import evaluate_run_dir
    from fgslam.report import metrics_table
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    with run_log(run_dir):
        result(metrics_table(evaluate_run_dir(run_dir, progress=_progress(args))))


def _cmd_demo(args) -> None:
    from fgslam.pipeline import demo
    demo(args.out, progress=_progress(args))


def _cmd_export(args) -> None:
    from fgslam.console import result
    from fgslam.export import export_run
    out = export_run(args.run_dir, args.to, args.out, progress=_progress(args))
    result(f"{args.to} export written to {out}")


def _cmd_view(args) -> None:
    from fgslam.viz import view
    view(Path(args.run_dir))


COMMANDS = {"synth": _cmd_synth, "info": _cmd_info, "ate": _cmd_ate, "run": _cmd_run, "batch": _cmd_batch,
            "eval": _cmd_eval, "demo": _cmd_demo, "view": _cmd_view, "export": _cmd_export}


def user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean bad input (shown as one line), not a bug (shown as a traceback)."""
    from fgslam.config import ConfigError
    errors: list[type[BaseException]] = [ConfigError, FileNotFoundError, NotImplementedError]
    try:
        from fgslam.data import DatasetError
        errors.append(DatasetError)
    except ImportError:
        pass
    return tuple(errors)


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


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_console(args.verbosity)
    try:
        COMMANDS[args.command](args)
    except user_errors() as exc:
        print(f"fgslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
