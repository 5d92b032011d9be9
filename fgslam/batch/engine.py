"""Ray runs the sweep: one task per run (and per synthetic scene to render), on this machine or a cluster.

The only module that imports Ray. Without an address Ray starts on this machine and stops at the end;
with one (`ray start --head` on one node, `ray start --address=HEAD:6379` on the others) the tasks go to
that cluster, whose nodes must see the same paths (a shared file system) and have fgslam installed.
Workers are reused between runs (Ray's default: a fresh process would pay the imports and numba's
compilation, about 15 s, per run); every run seeds itself, so it does not depend on what ran before it in
the same process (tests/test_batch.py compares batch runs with `fgslam run`). Ray's scheduler decides
how many run at once from the spec's `num_cpus`; `max_parallel` caps that by keeping at most that many
submitted (Ray's pattern for limiting pending tasks). Worker output stays in the run directories
(`run.log`); the driver shows one bar and one line per finished run.
"""
from __future__ import annotations

import logging

from tqdm import tqdm

from fgslam.batch.spec import Run, Spec, SpecError
from fgslam.batch.state import scene_ready, write_record
from fgslam.batch.task import execute, render_scene
from fgslam.console import LOG

CANCEL_GRACE_S = 60          # after Ctrl-C: time the interrupted runs get to write their partial run directories


def _ray():
    try:
        import ray
    except ImportError:
        raise SpecError("fgslam batch runs on Ray, which is not installed: pip install 'fgslam[batch]' "
                        "(make install includes it)") from None
    return ray


def connect(address: str | None, num_cpus: int | None) -> bool:
    """Join the cluster at `address`, or start Ray on this machine with `num_cpus` (default all); True when
    this call started Ray (the caller stops it)."""
    ray = _ray()
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    return True


def _error(exc: Exception, run: Run) -> str:
    """One line for a task that Ray could not complete (its scene failed, its worker died)."""
    cause = getattr(exc, "cause", None) or exc             # a task's own exception, inside Ray's wrapper
    lines = str(cause).strip().splitlines() or [""]
    return f"{run.entry}: {type(cause).__name__}: {lines[0]}"


def run_all(spec: Spec, todo: list[Run], address: str | None = None, max_parallel: int | None = None,
            num_cpus: int | None = None, progress: bool = True, on_done=None) -> None:
    """Run `todo` on Ray; `on_done(run, record)` after each. Ctrl-C cancels what has not finished, gives the
    running ones CANCEL_GRACE_S to write their partial run directories, and re-raises."""
    if max_parallel is not None and max_parallel < 1:
        raise SpecError(f"--max-parallel expects a number >= 1, got {max_parallel}")
    ray = _ray()
    started = connect(address, num_cpus)
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        if cpus < spec.num_cpus:
            raise SpecError(f"{spec.path}: num_cpus: each run asks for {spec.num_cpus:g} CPUs, the Ray cluster has "
                            f"{cpus:g}")
        _run(ray, spec, todo, max_parallel or len(todo), progress, on_done)
    finally:
        if started:
            ray.shutdown()


def _run(ray, spec: Spec, todo: list[Run], limit: int, progress: bool, on_done) -> None:
    render = ray.remote(num_cpus=1)(render_scene)
    task = ray.remote(num_cpus=spec.num_cpus, max_retries=0)(execute)
    scenes = {run.scene.name: run.scene for run in todo if run.scene and not scene_ready(run.scene)}
    rendered = {name: render.remote(scene) for name, scene in scenes.items()}
    queue, pending = list(reversed(todo)), {}
    bar = tqdm(total=len(spec.runs), initial=len(spec.runs) - len(todo), unit="run", desc="batch",
               disable=not progress)
    failed = 0
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                run = queue.pop()
                deps = [rendered[run.scene.name]] if run.scene and run.scene.name in rendered else []
                pending[task.remote(run, *deps)] = run
            [ref], _ = ray.wait(list(pending), num_returns=1)
            run = pending.pop(ref)
            try:
                record = ray.get(ref)
            except ray.exceptions.RayError as exc:
                record = write_record(run, "failed", _error(exc, run))
            failed += record["status"] != "ok"
            bar.update()
            bar.set_postfix(failed=failed)
            _report(run, record)
            if on_done:
                on_done(run, record)
    except KeyboardInterrupt:
        LOG.warning("interrupted: cancelling %d runs (finished run directories stay)", len(pending) + len(queue))
        for ref in pending:
            ray.cancel(ref)
        if pending:
            ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_GRACE_S)
        raise
    finally:
        bar.close()


def _report(run: Run, record: dict) -> None:
    if record["status"] == "ok":
        LOG.info("ok      %s (%.0f s)", run.name, record["wall_s"])
    else:
        LOG.warning("%-7s %s: %s", record["status"], run.name, record["error"])
