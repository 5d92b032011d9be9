"""Ctrl-C and SIGTERM as a flag that a run checks between its steps.

Python runs a signal handler between two bytecodes of the main thread, and that may be inside a GTSAM
`CustomFactor` callback or beside a numba kernel: an exception raised there comes back out of the C++
side as a `SystemError` with the state half-updated. So while `catching()` is active the handler only
records the signal, and `check()`, called between frames, optimisation steps and stages (every
`console.stage` and every step of its bar), raises `Interrupted` where the state is whole. The run then
writes what it has finished and exits 130. A second signal is acknowledged on stderr (what is finished is
still written, which takes seconds); a third ends the process at once, leaving a folder marked incomplete.

`where` names the step the run is in, so an interrupt or a failure can say where it stopped.
"""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

EXIT_INTERRUPTED = 130
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised by `StopFlag.check()` after SIGINT or SIGTERM (a KeyboardInterrupt, so `except Exception`
    never swallows it)."""

    def __init__(self, signame: str, where: str):
        super().__init__(f"{signame} during {where}")
        self.signame, self.where = signame, where


class StopFlag:
    def __init__(self):
        self.signum: int | None = None
        self.count = 0
        self.where = "start-up"
        self.held = False
        self.active = False      # inside `catching()`
        self.installed = False   # `install()`: the handlers are this process's for good

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def signame(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    def check(self) -> None:
        """Raise `Interrupted` if a signal has arrived (call only where the state is whole)."""
        if self.signum is not None and not self.held:
            raise Interrupted(self.signame, self.where)

    @contextmanager
    def holding(self):
        """No stop inside the block: writing what is finished after a stop goes through the same stages."""
        held, self.held = self.held, True
        try:
            yield
        finally:
            self.held = held

    def at(self, where: str) -> None:
        """The run has entered step `where`: stop here if a signal has arrived."""
        self.where = where
        self.check()

    def request(self, signum: int = signal.SIGINT) -> None:
        """What the handler does; also how a test or a caller asks the run to stop."""
        self.count += 1
        if self.count == 1:
            self.signum = signum
        elif self.count == 2:
            os.write(2, b"fgslam: stopping, writing what is finished (a third signal quits without it)\n")
        else:
            os._exit(EXIT_INTERRUPTED)

    def _handle(self, signum, _frame) -> None:
        if not self.active:     # outside a run (synth, eval): stop at once, as Python would
            raise KeyboardInterrupt(signal.Signals(signum).name)
        self.request(signum)

    def install(self) -> None:
        """The handlers for the rest of the process (the command line's own process). After a stopped run
        the process only exits, and later signals are ignored: the interpreter's shutdown resets Python's
        handlers to the default, so a second Ctrl-C then would kill it or print a traceback."""
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                signal.signal(s, self._handle)
            self.installed = True

    @contextmanager
    def catching(self):
        """Turn SIGINT and SIGTERM into the flag for the block (main thread only: elsewhere Python cannot
        install handlers, and the caller keeps its own)."""
        self.signum, self.count, self.where, self.held, self.active = None, 0, "start-up", False, True
        main = threading.current_thread() is threading.main_thread()
        previous = {s: signal.signal(s, self._handle) for s in SIGNALS} if main else {}
        try:
            yield self
        finally:
            ending = self.installed and self.signum is not None
            for s, handler in previous.items():
                signal.signal(s, signal.SIG_IGN if ending else handler)
            self.signum, self.active = None, False


STOP = StopFlag()
