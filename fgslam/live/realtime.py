"""Frames at the pace they arrive (`pipeline.realtime`, `fgslam run --realtime`), as a live camera gives them.

Tracking always takes the newest frame that has arrived; the older ones that arrived while it was busy are
dropped, so it never lags behind the camera by more than a frame. Two kinds of arrival:
- `played`: a sequence known ahead (a `Dataset`: video, image folder, TUM ...) plays at its timestamps' pace
  against a clock: frame i arrives `t_i - t_0` seconds after the first is asked for;
- `NewestOnly`: a live source (a camera, a stream, any iterator) delivers when it delivers, read on a thread
  of its own.
Every dropped frame's index goes to the list the run keeps (`Session.dropped`: `run_info.json` counts and
lists them) and the end of the frame loop says how many in the log: never silently. The wait for a frame to
arrive counts as its loading time (`run_info.json` per frame). The trajectory then holds
the frames tracked; the evaluation associates it with GT by timestamp, so the gaps only leave frames unscored.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np

from fgslam.console import LOG
from fgslam.data.errors import DatasetError
from fgslam.runtime.stop import STOP


class Clock:
    """Seconds on a monotonic clock, and a way to wait for them (tests give a clock of their own)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def played(dataset, dropped: list[int], clock: Clock | None = None) -> Iterator:
    """The frames of `dataset` as a camera would deliver them, at its timestamps' pace on `clock`. Each request
    takes the newest frame arrived (or waits for the next one) and appends the indices of those it passed
    over to `dropped`; the last frame is always taken. Raises DatasetError for timestamps that go back."""
    offsets = np.asarray(dataset.timestamps, dtype=np.float64)
    back = np.flatnonzero(np.diff(offsets) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise DatasetError(f"{dataset.path}: pipeline.realtime plays the frames at their timestamps, but frame {i} "
                           f"({offsets[i]:.6f}) comes before frame {i - 1} ({offsets[i - 1]:.6f})")
    return _play(dataset, offsets - offsets[0], dropped, clock or Clock())


def _play(dataset, offsets: np.ndarray, dropped: list[int], clock: Clock) -> Iterator:
    start, elapsed, following = clock.now(), 0.0, 0
    while following < len(offsets):
        if elapsed < offsets[following]:
            clock.sleep(offsets[following] - elapsed)
            newest = following
        else:
            newest = int(np.searchsorted(offsets, elapsed, side="right")) - 1
        dropped.extend(range(following, newest))
        yield dataset[newest]
        following = newest + 1
        elapsed = clock.now() - start       # the next request: once the caller is done with this frame


def report_dropped(dropped: list[int], total: int) -> None:
    """The log line that ends a realtime run's frame loop (`total`: the frames tracked or dropped)."""
    if dropped:
        LOG.warning("realtime: %d of %d frames dropped (tracking fell behind them; run_info.json lists them)",
                    len(dropped), total)
    else:
        LOG.info("realtime: no frame dropped (%d frames)", total)


class NewestOnly:
    """The items of `source`, an iterator that blocks until its next item comes (a camera, a stream), read on a
    thread as they come. Iterating takes the newest item; each one superseded before it was taken has its
    index (an item is `(index, ...)`) appended to `dropped`. An error of `source` is raised where the next
    item is asked for; `close()` ends the reading after the item it is waiting for (then `source.close()`)."""

    POLL_S = 0.1     # how often a wait for the next item looks for a stop request (fgslam/runtime/stop.py)

    def __init__(self, source: Iterator, dropped: list[int]):
        self._source, self._dropped = source, dropped
        self._ready = threading.Condition()
        self._newest = None
        self._ended, self._closed, self._error = False, False, None
        threading.Thread(target=self._read, name="frames", daemon=True).start()

    def _read(self) -> None:
        try:
            for item in self._source:
                with self._ready:
                    if self._closed:
                        break
                    if self._newest is not None:
                        self._dropped.append(self._newest[0])
                    self._newest = item
                    self._ready.notify()
        except BaseException as error:      # raised in the caller's thread
            self._error = error
        finally:
            if hasattr(self._source, "close"):
                self._source.close()
            with self._ready:
                self._ended = True
                self._ready.notify()

    def __iter__(self):
        return self

    def __next__(self):
        with self._ready:
            while not self._ready.wait_for(lambda: self._newest is not None or self._ended, self.POLL_S):
                STOP.check()
            if self._newest is None:
                if self._error is not None:
                    raise self._error
                raise StopIteration
            item, self._newest = self._newest, None
        return item

    def close(self) -> None:
        with self._ready:
            self._closed = True


def dataset_frames(cfg: dict, dataset, dropped: list[int], clock: Clock | None = None) -> tuple[Iterator, int]:
    """(frames, how many the dataset holds) of a run over `dataset`: every frame in order, or with
    `pipeline.realtime` as `played` delivers them (the ones dropped to `dropped`)."""
    if cfg["pipeline"]["realtime"]:
        return played(dataset, dropped, clock), len(dataset)
    return (dataset[i] for i in range(len(dataset))), len(dataset)
