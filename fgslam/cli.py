"""The `fgslam` command line: run, batch, eval, refine, demo, synth, view, export, info, ate.

Each subcommand's arguments (parsed in `fgslam.arguments`) go to one library function, so everything
the CLI does is also available from Python. Errors a user can fix (bad paths, bad keys) print one line
and exit with status 2 instead of a traceback.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from fgslam import package_version
from fgslam.arguments import parse_args, progress_of, run_from_cli, synth_from_cli, web_address
from fgslam.console import configure_console
from fgslam.errors import FgslamError

__all__ = ["main", "parse_args"]


def _cmd_synth(args) -> None:
    print(f"synthetic scene written to {synth_from_cli(args)}")


def _cmd_info(args) -> None:
    from fgslam.config import CONFIG_DIR, packaged_configs
    from fgslam.runtime import weights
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


def _cmd_run(args) -> None:
    run_from_cli(args)


def _cmd_batch(args) -> None:
    from fgslam.batch import run_batch
    run_batch(args.spec, out=args.out, address=args.address, max_parallel=args.max_parallel, num_cpus=args.num_cpus,
              table_only=args.table_only, progress=progress_of(args))


def _cmd_eval(args) -> None:
    from fgslam.console import result, run_log
    from fgslam.eval.run import check_run_dir, evaluate_run_dir
    from fgslam.rundir.report import metrics_table
    run_dir = Path(args.run_dir)
    check_run_dir(run_dir)
    with run_log(run_dir):
        result(metrics_table(evaluate_run_dir(run_dir, progress=progress_of(args))))


def _cmd_demo(args) -> None:
    from fgslam.pipeline import demo
    demo(args.out, progress=progress_of(args), overwrite=args.overwrite)


def _cmd_refine(args) -> None:
    from fgslam.refine import refine_run
    refine_run(args.run_dir, out=args.out, overwrite=args.overwrite, progress=progress_of(args),
               iterations=args.iterations, resolution=args.resolution, poses=args.poses, views=args.views,
               budget_s=args.budget)


def _cmd_export(args) -> None:
    from fgslam.console import result
    from fgslam.export import export_run
    out = export_run(args.run_dir, args.to, args.out, progress=progress_of(args), data=args.data,
                     resolution=args.resolution, centre_principal_point=args.centre_principal_point)
    result(f"{args.to} export written to {out}")


def _cmd_view(args) -> None:
    address = web_address(args)
    if address is None:
        from fgslam.viz.desktop import view_recording
        view_recording(Path(args.run_dir))
    else:
        from fgslam.viz.web import serve
        serve(Path(args.run_dir), *address)


COMMANDS = {"synth": _cmd_synth, "info": _cmd_info, "ate": _cmd_ate, "run": _cmd_run, "batch": _cmd_batch,
            "eval": _cmd_eval, "refine": _cmd_refine, "demo": _cmd_demo, "view": _cmd_view, "export": _cmd_export}


def _failure_status(exc: BaseException) -> int:
    """2 for bad input, 1 for a crash (the failed run's traceback is in its run.log)."""
    return 2 if isinstance(exc.__cause__, FgslamError) else 1


def main(argv: list[str] | None = None) -> int:
    """The command line; `argv` None: this process's own (the console script, `python -m fgslam.cli`), whose
    signal handling then lasts until the process has exited (fgslam/runtime/stop.py `install`)."""
    from fgslam.rundir import RunFailed
    from fgslam.runtime.stop import EXIT_INTERRUPTED, STOP
    if argv is None:
        STOP.install()
    args = parse_args(argv)
    configure_console(args.verbosity)
    try:
        COMMANDS[args.command](args)
    except FgslamError as exc:
        print(f"fgslam {args.command}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"fgslam {args.command}: error: {exc}", file=sys.stderr)
        return _failure_status(exc)
    except KeyboardInterrupt as exc:       # a signal outside a run's own handling (fgslam/runtime/stop.py)
        print(f"fgslam {args.command}: interrupted{f' ({exc})' if str(exc) else ''}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
