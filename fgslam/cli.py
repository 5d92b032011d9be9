"""The `fgslam` command line: run, eval, demo, synth, view, info, ate.

Each subcommand parses its arguments here and calls one library function, so everything the CLI
does is also available from Python. Errors a user can fix (bad paths, bad keys) print one line and
exit with status 2 instead of a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="dataset config (configs/tum.yaml, ...); base.yaml if omitted")
    p.add_argument("--data", default=None, help="dataset folder (overrides data.path)")
    p.add_argument("--out", default=None, help="run directory (default runs/<dataset>-<time>)")
    p.add_argument("--frames", default=None, help="frame selection A:B[:S]")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None)
    p.add_argument("--tracking-only", action="store_true", help="disable mapping: trajectory and metrics only")
    p.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. tracking.flow=spynet)")


def _version() -> str:
    """The installed distribution's version (what `pip show fgslam` says)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("fgslam")
    except PackageNotFoundError:
        return "unknown (not installed: run `make install` or `pip install .`)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fgslam", description=(
        "ConfidentSplat: RGB-only 3D Gaussian Splatting SLAM around a GTSAM factor graph."))
    parser.add_argument("--version", action="version", version=f"fgslam {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    _add_run_args(sub.add_parser("run", help="run SLAM on a dataset and evaluate it"))

    p = sub.add_parser("eval", help="recompute metrics.json and report.md of a run directory")
    p.add_argument("run_dir")

    p = sub.add_parser("demo", help="generate the synthetic scene and run the full pipeline on it")
    p.add_argument("--out", default=None)

    p = sub.add_parser("synth", help="render the procedural synthetic scene (TUM layout)")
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

    p = sub.add_parser("view", help="open a run's recording.rrd in the rerun viewer")
    p.add_argument("run_dir")

    p = sub.add_parser("info", help="print a dataset summary as JSON")
    p.add_argument("--data", required=True)
    p.add_argument("--dataset", default=None, choices=["tum", "replica", "scannet", "folder"],
                   help="dataset kind (auto-detected when omitted)")
    p.add_argument("--config", default=None)
    p.add_argument("overrides", nargs="*")

    p = sub.add_parser("ate", help="absolute trajectory error of EST against GT (TUM files) as JSON")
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


def _cmd_synth(args) -> None:
    from fgslam.synth import generate
    from fgslam.synth_forward import generate_forward
    if args.path == "orbit":
        if args.speed is not None:
            raise SystemExit("fgslam synth: --speed is for --path corridor | street")
        out = generate(args.out, frames=args.frames, size=_parse_size(args.size), loop=args.loop, seed=args.seed,
                       laps=args.laps, progress=True)
    else:
        if args.loop or args.laps is not None:
            raise SystemExit("fgslam synth: --loop and --laps are for --path orbit")
        out = generate_forward(args.out, args.path, frames=args.frames, speed=args.speed, size=_parse_size(args.size),
                               seed=args.seed, progress=True)
    print(f"synthetic scene written to {out}")


def _cmd_info(args) -> None:
    from fgslam.config import load_config
    from fgslam.data import dataset_from_config, dataset_info
    cfg = load_config(args.config, args.overrides)
    data = cfg["data"]
    data["path"] = args.data
    if not args.config:             # without a config: the dataset's own kind and native size
        data["kind"], data["size"] = None, None
    data["kind"] = args.dataset or data["kind"]
    # the summary (sizes, intrinsics, GT) is the same rectified or not: skip the rolling-shutter rate pass
    print(json.dumps(dataset_info(dataset_from_config(cfg, rectify=False))))


def _cmd_ate(args) -> None:
    from fgslam.eval.trajectory import ate
    print(json.dumps(ate(args.est, args.gt, align=args.align)))


def config_from_cli(args) -> dict:
    """The config of `fgslam run`: --config, then the key=value overrides, then --data, --out, --frames, --device."""
    import torch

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
    cfg = load_config(args.config, overrides)
    if cfg["device"] == "cuda" and not torch.cuda.is_available():
        raise SystemExit("fgslam run: --device cuda was asked for but torch has no CUDA device")
    return cfg


def run_from_cli(args) -> Path:
    from fgslam.pipeline import run
    return run(config_from_cli(args), tracking_only=args.tracking_only)


def _cmd_run(args) -> None:
    run_from_cli(args)


def _cmd_eval(args) -> None:
    from fgslam.evaluate import evaluate_run_dir
    from fgslam.report import metrics_table
    print(metrics_table(evaluate_run_dir(Path(args.run_dir))))


def _cmd_demo(args) -> None:
    from fgslam.pipeline import demo
    demo(args.out)


def _cmd_view(args) -> None:
    from fgslam.viz import view
    view(Path(args.run_dir))


COMMANDS = {"synth": _cmd_synth, "info": _cmd_info, "ate": _cmd_ate, "run": _cmd_run,
            "eval": _cmd_eval, "demo": _cmd_demo, "view": _cmd_view}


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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except user_errors() as exc:
        print(f"fgslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
