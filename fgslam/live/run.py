"""Poses as the frames come: `fgslam.stream(cfg, source)` tracks one frame at a time and yields its pose as soon
as it is known; `finish()` then runs the closing stages of `fgslam run` (without a run directory).

    run = fgslam.stream(cfg, 0, camera=[525.0, 525.0, 319.5, 239.5])    # the first webcam
    for result in run:                       # a FrameResult per frame tracked
        draw(result.pose, result.corrections)
        if done():
            break
    session = run.finish()                   # final BA, the rest of the map; session.result: the trajectory

It is the loop `fgslam run` runs (fgslam/session/__init__.py), fed one frame at a time and never asked how many will
come. With `pipeline.realtime` the frames come at their own pace and the ones tracking has no time for are
dropped (fgslam/live/realtime.py). `fgslam.session.stream(cfg, dataset)` is the same run over a dataset, to its end.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from fgslam.errors import ConfigError
from fgslam.live.realtime import Clock, dataset_frames
from fgslam.live.sources import live_source
from fgslam.session import Session


@dataclass(frozen=True)
class FrameResult:
    """One frame, as soon as it is tracked. `pose`: camera-to-world T_wc (4x4) as known then: a keyframe's own, a
    non-keyframe's from its flow to the last keyframe (`finish()` re-solves every non-keyframe between the
    keyframes around it). `corrections`: frame index -> T_wc of each earlier keyframe whose pose has changed
    since it was last reported (the tracking window, loop closure, global BA; a frame made a keyframe after
    the fact), so that the keyframes a caller holds stay those of the graph."""

    index: int                  # the dataset's frame index; a live source counts its frames from 0
    timestamp: float
    pose: np.ndarray
    is_keyframe: bool
    corrections: dict[int, np.ndarray]


class LiveRun:
    """What `fgslam.stream` returns: iterate it for the `FrameResult`s (iterating again goes on where it
    stopped), then `finish()`."""

    def __init__(self, cfg: dict, source, camera=None, progress: bool = False, flow=None, prior=None, plugins=(),
                 clock: Clock | None = None):
        from fgslam.tracking.self_calibration import calibrate, given_record
        if hasattr(source, "camera") and hasattr(source, "timestamps"):        # a Dataset
            dataset, intrinsics = calibrate(cfg, source, flow=flow, progress=progress)
            live = None
        else:
            live = live_source(source, camera if camera is not None else cfg["data"]["intrinsics"], cfg["data"])
            dataset, intrinsics = live.sequence, given_record(live.sequence)
        try:
            if live is not None:
                check_live_config(cfg, plugins, live.name)
            self.session = Session(cfg, dataset, None, progress=progress, flow=flow, prior=prior, plugins=plugins,
                                   intrinsics=intrinsics)
        except BaseException:
            if live is not None:
                live.close()
            raise
        if live is None:
            self._frames, self._total = dataset_frames(cfg, dataset, self.session.dropped, clock)
        else:
            dataset.graph = self.session.tracker.graph
            self._frames, self._total = live.frames(cfg["pipeline"]["realtime"], self.session.dropped), None
        self._live = live
        self._reported: dict[int, np.ndarray] = {}       # keyframe id -> the pose last reported
        self._seen: dict[int, int] = {}                  # keyframe id -> its revision when last compared
        self._finished = False

    @property
    def dropped(self) -> list[int]:
        """The frames `pipeline.realtime` has dropped so far."""
        return self.session.dropped

    def __iter__(self) -> Iterator[FrameResult]:
        if self._finished:
            raise RuntimeError("fgslam.stream: finish() has run; no more frames are taken")
        try:
            for frame in self.session.track_frames(self._frames, self._total):
                yield self._result(frame)
        except GeneratorExit:           # the caller's loop ended early: the source stays open for the next one
            raise
        except BaseException:
            self._close()
            raise

    def _result(self, frame) -> FrameResult:
        tracker = self.session.tracker
        with self.session.lock:
            keyframes = tracker.graph.keyframes
            pose = tracker.latest_pose()
            corrections = {}
            for kf in keyframes:
                if self._seen.get(kf.id) == kf.revision:      # untouched since it was last compared
                    continue
                if kf.frame == frame.index:
                    self._reported[kf.id] = pose.copy()
                    continue
                self._seen[kf.id] = kf.revision
                if kf.id not in self._reported or not np.array_equal(self._reported[kf.id], kf.pose):
                    self._reported[kf.id] = kf.pose.copy()
                    corrections[kf.frame] = kf.pose.copy()
        return FrameResult(frame.index, frame.timestamp, pose, keyframes[-1].frame == frame.index, corrections)

    def run(self) -> Session:
        """Every frame without a result per frame, then `finish()`."""
        self.session.process_frames(self._frames, self._total)
        return self.finish()

    def finish(self) -> Session:
        """Take no more frames (a live source is closed), then the closing stages: final global BA, the keyframes
        not mapped yet, refinement, every frame's final pose. Returns the session: `session.result` is the
        trajectory (a `TrackingResult`), `session.dropped` the frames realtime dropped, `session.mapper` the map."""
        if not self._finished:
            self._close()
            self.session.complete()
            self._finished = True
        return self.session

    def _close(self) -> None:
        self._frames.close()
        if self._live is not None:          # also when no frame was asked for (the generator never started)
            self._live.close()


def check_live_config(cfg: dict, plugins, name: str) -> None:
    """ConfigError for what needs the whole sequence ahead, which a live source cannot give."""
    needs = {"tracking.source": cfg["tracking"]["source"] != "slam",
             "tracking.refine_intrinsics": bool(cfg["tracking"]["refine_intrinsics"]),
             "data.rolling_shutter": bool(cfg["data"]["rolling_shutter"]),
             "graph.plugins": bool([*cfg["graph"]["plugins"], *plugins])}
    for key, set_ in needs.items():
        if set_:
            raise ConfigError(f"{key}: needs the whole sequence ahead (poses, opening frames, timestamps), which "
                              f"{name}, a live source, does not have")


def stream(cfg: dict, source, camera=None, progress: bool = False, flow=None, prior=None, plugins=(),
           clock: Clock | None = None) -> LiveRun:
    """A SLAM run over `source` that yields a `FrameResult` (index, timestamp, T_wc pose, is_keyframe, corrections
    of earlier keyframes) for each frame as soon as it is tracked; its `finish()` runs the closing stages and
    returns the session (`session.result`: the trajectory), as `fgslam.session.stream` does.

    `cfg`: a config (`fgslam.config.load_config`). `source`: a Dataset (`fgslam.data.open_dataset`); an iterable
    of `(timestamp s, image RGB uint8 HxWx3)` pairs; a `cv2.VideoCapture`, a device index or a stream URL (frames
    stamped as they arrive). A source that is not a Dataset needs `camera` ([fx, fy, cx, cy] of its images, or a
    `fgslam.data.Camera`), else `data.intrinsics`; `data.size` / `data.pixels` and `data.distortion` apply to
    its frames. With `pipeline.realtime` a Dataset plays at its timestamps' pace on `clock` (default the wall
    clock) and any source drops the frames tracking falls behind (`LiveRun.dropped`). `flow`, `prior` and
    `plugins` are `fgslam.session.Session`'s."""
    return LiveRun(cfg, source, camera, progress=progress, flow=flow, prior=prior, plugins=plugins, clock=clock)
