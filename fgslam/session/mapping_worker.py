"""The mapping thread (`pipeline.mode: async`)."""
from __future__ import annotations

import queue
import threading

from fgslam.errors import one_line
from fgslam.runtime.stop import STOP, Interrupted


class MappingWorker:
    """Runs `fn(kf_ids)` on one background thread, in submission order (`pipeline.mode: async`).

    Tracking goes on while the map is optimised, as in the paper's two threads; an exception in
    the worker is re-raised in the caller at the next `submit` or at `close`. After a stop request
    (`fgslam.runtime.stop`) the job in progress ends at its next step and the queued ones are dropped: the
    caller's thread stops at its own next check.
    """

    def __init__(self, fn):
        self.fn, self.jobs, self.error, self.cancelled = fn, queue.Queue(), None, False
        self.on_done = None        # called after each job (close() shows the queue draining)
        self.busy = False
        self.thread = threading.Thread(target=self._loop, name="mapping", daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while (ids := self.jobs.get()) is not None:
            self.busy = True
            if self.error is None and not (self.cancelled or STOP.requested):
                try:
                    self.fn(ids)
                except Interrupted:
                    pass
                except BaseException as exc:  # surfaced in the caller's thread
                    self.error = exc
            self.busy = False
            if self.on_done is not None:
                try:
                    self.on_done()
                except Interrupted:   # a stop while the queue drains drops the rest of it
                    self.cancelled = True

    def _raise(self) -> None:
        if self.error is not None:
            raise RuntimeError(f"the mapping thread failed: {one_line(self.error)}") from self.error

    @property
    def pending(self) -> int:
        """Jobs submitted and not yet finished (approximate while the thread runs)."""
        return self.jobs.qsize() + int(self.busy)

    def submit(self, ids: list[int]) -> None:
        self._raise()
        self.jobs.put(ids)

    def close(self, cancel: bool = False, on_done=None) -> None:
        """Wait for the queued jobs (`cancel`: only the one in progress), `on_done()` after each, and
        re-raise a worker error (`cancel`: keep it, the caller is already handling a failure)."""
        self.cancelled = self.cancelled or cancel
        self.on_done = on_done
        if self.thread.is_alive():
            self.jobs.put(None)
            self.thread.join()
        if not cancel:
            self._raise()
