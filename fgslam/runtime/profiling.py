"""Process measurements a run reports about itself (run_info.json, bench/scaling.py)."""
from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field


def peak_rss_mb() -> float:
    """The process's peak resident set size so far, in MiB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass
class FrameLog:
    """Per input frame: its wall time (with the backend and map work it triggered), each stage's share
    of it, the keyframe and Gaussian counts after it and the peak RSS so far. What `bench/scaling.py`
    reads to show whether the cost per frame grows with the video."""

    seconds: list[float] = field(default_factory=list)
    stage_seconds: dict[str, list[float]] = field(default_factory=dict)
    keyframes: list[int] = field(default_factory=list)
    gaussians: list[int] = field(default_factory=list)
    peak_rss_mb: list[float] = field(default_factory=list)

    def record(self, seconds: float, stages_before: dict, stages_after: dict, keyframes: int,
               gaussians: int) -> None:
        index = len(self.seconds)
        for stage, total in stages_after.items():
            column = self.stage_seconds.setdefault(stage, [0.0] * index)
            column.append(total - stages_before.get(stage, 0.0))
        self.seconds.append(seconds)
        self.keyframes.append(int(keyframes))
        self.gaussians.append(int(gaussians))
        self.peak_rss_mb.append(peak_rss_mb())

    def as_dict(self) -> dict:
        """The run_info.json fields (`frame_seconds` and friends), rounded to what a timer resolves."""
        return {"frame_seconds": [round(t, 4) for t in self.seconds],
                "frame_stage_seconds": {k: [round(t, 4) for t in v] for k, v in self.stage_seconds.items()},
                "frame_keyframes": self.keyframes, "frame_gaussians": self.gaussians,
                "frame_peak_rss_mb": [round(m, 1) for m in self.peak_rss_mb]}


class StageTimes:
    """Seconds spent in each stage so far (`tracking`, `backend`, `mapping`, ...), added to from the tracking
    and the mapping thread: each sum and each copy under `lock`."""

    def __init__(self, lock):
        self.lock = lock
        self.seconds: dict[str, float] = {}

    def timed(self, stage: str, fn, *args):
        """`fn(*args)`, its time added to `stage`."""
        since = time.perf_counter()
        try:
            return fn(*args)
        finally:
            with self.lock:
                self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - since

    def totals(self) -> dict[str, float]:
        """A copy of the sums, taken under the lock they are added under."""
        with self.lock:
            return dict(self.seconds)
