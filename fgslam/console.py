"""What a run tells its user: progress bars, log lines on the console, and the run directory's `run.log`.

Console verbosity (`-q` / default / `-v`): quiet shows warnings and the command's results only, no
progress bars; the default adds progress bars and one line per stage after the frame loop; verbose
adds each stage's time and detail. `run.log` always gets everything at the verbose level, whatever
the console shows. `TQDM_DISABLE` (tqdm's own switch, any of 1/true/yes/on) turns the bars off too.
Log lines go through `tqdm.write`, so they never break a bar that is being drawn.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from fgslam.rundir import RunDir
from fgslam.runtime.stop import STOP

LOG = logging.getLogger("fgslam")
QUIET, NORMAL, VERBOSE = -1, 0, 1
_CONSOLE_LEVELS = {QUIET: logging.WARNING, NORMAL: logging.INFO, VERBOSE: logging.DEBUG}
_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def progress_enabled(requested: bool = True) -> bool:
    """`requested`, unless the environment sets TQDM_DISABLE (tqdm ignores it once `disable=` is passed,
    and every bar here passes it)."""
    return requested and os.environ.get("TQDM_DISABLE", "").strip().lower() not in ("1", "true", "yes", "on", "y", "t")


class _Console(logging.Handler):
    """Console lines printed above any progress bar instead of through it: fgslam's records from the
    chosen level, other libraries' (and Python warnings) from WARNING."""

    def __init__(self, level: int):
        super().__init__()
        self.ours = level

    def emit(self, record: logging.LogRecord) -> None:
        ours = record.name == LOG.name or record.name.startswith(LOG.name + ".")
        if record.levelno >= (self.ours if ours else logging.WARNING) and getattr(record, "console", True):
            tqdm.write(self.format(record), file=sys.stderr)


def configure_console(verbosity: int = NORMAL) -> None:
    """Show log records on the console at `verbosity` (QUIET, NORMAL or VERBOSE); idempotent."""
    root = logging.getLogger()
    for handler in [h for h in root.handlers if isinstance(h, _Console)]:
        root.removeHandler(handler)
    handler = _Console(_CONSOLE_LEVELS[verbosity])
    handler.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(handler)
    LOG.setLevel(logging.DEBUG)


def result(text: str) -> None:
    """A command's result (metrics, where the outputs are): stdout whatever the verbosity, and the run log."""
    print(text)
    LOG.info(text, extra={"console": False})


@contextmanager
def run_log(run_dir: Path):
    """Append fgslam's log records (at the verbose level), other libraries' warnings and Python warnings
    of the block to `run_dir/run.log`; an exception that ends the block is written there with its
    traceback before it propagates."""
    handler = logging.FileHandler(RunDir(run_dir).log, encoding="utf-8")
    handler.setFormatter(logging.Formatter(_FORMAT))
    root = logging.getLogger()
    root.addHandler(handler)
    LOG.setLevel(logging.DEBUG)
    logging.captureWarnings(True)
    try:
        yield handler
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt | SystemExit):
            LOG.warning("stopped: %s", type(exc).__name__, extra={"console": False})
        else:
            LOG.error("failed", exc_info=True, extra={"console": False})
        raise
    finally:
        logging.captureWarnings(False)
        root.removeHandler(handler)
        handler.close()


class Stage:
    """Handle of a running stage: `step(n)` or `each(items)` advance its bar, `note(text)` adds detail to its
    closing line."""

    def __init__(self, bar):
        self.bar, self.notes = bar, []

    def step(self, n: int = 1) -> None:
        """Advance the bar; between two steps is where a stop request (fgslam/runtime/stop.py) ends the stage."""
        if self.bar is not None:
            self.bar.update(n)
        STOP.check()

    def note(self, text: str) -> None:
        self.notes.append(text)

    def each(self, items):
        """`items`, one step after each has been used."""
        for item in items:
            yield item
            self.step()


@contextmanager
def stage(name: str, progress: bool, total: int | None = None, unit: str = "step"):
    """One stage after the frame loop: a progress bar when it has `total` steps and bars are on, else a
    starting line; its time and notes are logged at the verbose level when it ends. A stop request
    that has arrived ends the run here, before the stage starts."""
    STOP.at(name)
    bar = tqdm(total=total, desc=name, unit=unit) if total and progress else None
    if bar is None:
        LOG.info("%s ...", name)
    since = time.perf_counter()
    handle = Stage(bar)
    try:
        yield handle
    finally:
        if bar is not None:
            bar.close()
    notes = f" ({', '.join(handle.notes)})" if handle.notes else ""
    LOG.debug("%s: %.1f s%s", name, time.perf_counter() - since, notes)
