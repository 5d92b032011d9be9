"""`fgslam batch`: a sweep over datasets x configs x override grids x repeats, one Ray task per run.

`spec` reads the YAML into runs (each one `fgslam run` command line), `state` tells which run
directories are finished (resume), `task` is the work of one task, `engine` hands the tasks to Ray,
`table` writes results.csv and results.md. Only `engine` imports Ray, and only when there is work.
"""
from __future__ import annotations

from pathlib import Path

from fgslam.batch.spec import Spec, SpecError, load_spec
from fgslam.batch.state import is_finished
from fgslam.batch.table import write_tables
from fgslam.console import LOG, result

__all__ = ["SpecError", "load_spec", "run_batch"]


def run_batch(spec_path: str | Path, out: str | Path | None = None, address: str | None = None,
              max_parallel: int | None = None, num_cpus: int | None = None, table_only: bool = False,
              progress: bool = True) -> Spec:
    """Run what the spec asks for and has not finished, then write the tables; returns the spec (its runs
    and where they are). `table_only`: rebuild the tables from the run directories, run nothing."""
    spec = load_spec(spec_path, out)
    if not table_only:
        todo = [run for run in spec.runs if not is_finished(run)]
        LOG.info("%s: %d runs, %d finished, %d to run -> %s", spec.path, len(spec.runs), len(spec.runs) - len(todo),
                 len(todo), spec.out)
        if todo:
            from fgslam.batch.engine import run_all
            try:
                run_all(spec, todo, address, max_parallel, num_cpus, progress, on_done=lambda *_: write_tables(spec))
            except KeyboardInterrupt:
                write_tables(spec)
                raise SystemExit(130) from None
    rows = write_tables(spec)
    ok = sum(row["status"] == "ok" for row in rows)
    result(f"{ok} / {len(rows)} runs ok: {spec.out / 'results.csv'}, {spec.out / 'results.md'}")
    return spec
