"""One SLAM session: the streaming loop, and the state shared by tracking, backend, fusion and mapping.

There is one loop: `fgslam run` (`pipeline.run`: `Session(...)`, `process_frames()`, `finish()`), the
per-frame library form `fgslam.stream(cfg, source)` (fgslam/live.py: a pose as soon as each frame is tracked,
from a dataset, a camera or any iterator) and `stream(cfg, dataset)` here (the same run to its end: benchmarks,
tests; no run directory) all run it.

`Session.track_frames()` feeds each frame it is given (a dataset's in order, or what a realtime source
delivers: fgslam/realtime.py) to the tracker (`PosedTracker`, and no backend, when
`tracking.source` gives the poses: fgslam/data/pose_source.py). Each new keyframe runs the backend and goes to
the `MapFollower` (fgslam/map_follower.py), which maps it once its fusion neighbours exist and keeps the map
following the keyframes the frontend window and the backend move. `finish()` runs the final global BA, maps
what is left, refines, and writes outputs; after a stop request (fgslam/stop.py: checked before every frame
and every mapping step) or a failure, `write_partial()` writes what is finished instead.
An `on_backend` observer sees the map in step with the geometry right before and right after every
backend update (`BackendEvent`): how the map's alignment through loop closures is measured.
"""
from __future__ import annotations

import copy
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from fgslam.console import LOG, stage
from fgslam.data.pose_source import given_poses
from fgslam.heap import limit_heaps, release_freed
from fgslam.map_follower import MapFollower, make_mapper
from fgslam.profiling import FrameLog, StageTimes
from fgslam.realtime import dataset_frames, report_dropped
from fgslam.rundir import COMPLETE
from fgslam.stop import STOP
from fgslam.tracking.posed import PosedTracker
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker
from fgslam.viz.recorder import make_recorder

if TYPE_CHECKING:
    from fgslam.backend import BackendUpdate
    from fgslam.data.base import Frame


@dataclass
class BackendEvent:
    """One call to a `Session(on_backend=...)` observer. Stage "before": right before a backend run, once
    the map has followed the frontend's latest changes. Stage "after": right after a run that moved mapped
    keyframes (`update`), once the map has followed it; `refitted` are the keyframes it bent and re-fitted,
    `map_seconds` the time the map took to follow (deformation + re-fit). At both stages the mapped
    keyframes' poses (`session.mapper.keyframes`) are the graph's, so they can be rendered as they are."""

    stage: str                                  # "before" | "after"
    update: BackendUpdate | None = None         # stage "after"
    refitted: tuple[int, ...] = ()
    map_seconds: float = 0.0


def frontend_only(cfg: dict) -> dict:
    """A copy of `cfg` with the backend and the map switched off: the tracking frontend alone, through
    the same loop (benchmarks compare it with the full SLAM trajectory)."""
    cfg = copy.deepcopy(cfg)
    cfg["backend"].update(loop=False, global_ba=False)
    cfg["mapping"]["enabled"] = False
    return cfg


def stream(cfg: dict, dataset, progress: bool = False, flow=None, prior=None, plugins=()) -> Session:
    """`dataset` through the whole streaming loop as `cfg` configures it (tracking, backend and, with
    `mapping.enabled`, the map), closed with the final stages but without writing a run directory:
    the library form of `fgslam run`, for benchmarks and tests. `session.result` is the trajectory.
    `fgslam.stream` (fgslam/live.py) is the same run giving each frame's pose as soon as it is tracked."""
    from fgslam.self_calibration import calibrate
    dataset, intrinsics = calibrate(cfg, dataset, flow=flow, progress=progress)
    session = Session(cfg, dataset, None, progress=progress, flow=flow, prior=prior, plugins=plugins,
                      intrinsics=intrinsics)
    session.process_frames(*dataset_frames(cfg, dataset, session.dropped))
    session.complete()
    return session


class Session:
    def __init__(self, cfg: dict, dataset, run_dir: Path | None, progress: bool = True, on_backend=None,
                 flow=None, prior=None, plugins=(), intrinsics: dict | None = None):
        """`on_backend(event: BackendEvent)`, if given, observes every backend update (sequential mode only:
        in async mode the map belongs to the mapping thread). To show it a map in step with the geometry,
        the map follows the frontend's changes before each backend run instead of at the next mapping step.
        `flow` and `prior` replace the ones the config names; without a `run_dir` nothing is logged or
        cached (`finish` needs one, `complete` does not). `plugins` (`graph.plugins` names or factories,
        fgslam/plugins) come after the config's `graph.plugins`. `intrinsics`: how the camera's intrinsics were
        obtained (fgslam/self_calibration.py; `run_info.json` keeps it); the dataset's camera must not be a guess."""
        from fgslam.flow import make_flow_from_config
        from fgslam.plugins import RunView, load_plugins
        from fgslam.priors import prior_from_config

        limit_heaps()                    # before the mapping thread and the workers start allocating
        self.cfg, self.dataset, self.progress = cfg, dataset, progress
        self.run_dir = Path(run_dir) if run_dir is not None else None
        if dataset.camera.estimated:
            raise ValueError("Session: the dataset's intrinsics are a guess (data.intrinsics: auto); estimate them "
                             "first (fgslam.self_calibration.calibrate)")
        self.camera = dataset.camera
        self.intrinsics_record = intrinsics
        self.intrinsics = tuple(float(v) for v in self.camera.intrinsics)
        t = cfg["tracking"]
        self.given_poses = given_poses(t, dataset)     # None: SLAM estimates the poses
        self.prior = prior if prior is not None else prior_from_config(cfg, run_dir)
        self.flow = flow if flow is not None else make_flow_from_config(t, device=cfg["device"])
        settings = TrackerSettings.from_config(t)
        self.plugins = load_plugins([*cfg["graph"]["plugins"], *plugins], RunView(cfg, dataset, t["stride"]))
        if self.plugins:
            LOG.info("graph plug-ins: %s", ", ".join(self.plugins.labels))
        if self.given_poses is None:
            self.tracker = Tracker(self.intrinsics, settings, self.flow, prior=self.prior, plugins=self.plugins)
        else:
            self.tracker = PosedTracker(self.intrinsics, settings, self.flow, self.given_poses, prior=self.prior,
                                        plugins=self.plugins)
        mode = cfg["pipeline"]["mode"]
        if mode not in ("sequential", "async"):
            raise ValueError(f"pipeline.mode must be sequential or async, got {mode!r}")
        if on_backend is not None and mode == "async" and cfg["mapping"]["enabled"]:
            raise ValueError("Session(on_backend=...) needs pipeline.mode: sequential (the map belongs to the "
                             "mapping thread in async mode)")
        self.lock = threading.RLock()   # the tracker's geometry, shared with the mapping thread
        self.timer = StageTimes(self.lock)
        self.recorder = None if self.run_dir is None else \
            make_recorder(cfg, self.run_dir, self.camera, self.timer.totals)
        self.follower = None if not cfg["mapping"]["enabled"] else \
            MapFollower(make_mapper(cfg), self.tracker.graph, cfg, dataset, self.prior, self.lock, self.timer,
                        self.recorder)
        self.backend = self._make_backend(cfg)
        self.on_backend = on_backend
        self.last_update: BackendUpdate | None = None      # the newest backend update
        self.result = None                                 # TrackingResult, once complete() has run
        self.info: dict | None = None                      # run_info.json, once finish() has written it
        self.frames_done = 0                               # frames tracked
        self.dropped: list[int] = []                       # frames a realtime source had to drop (fgslam/realtime.py)
        self.uninformative: list[int] = []                 # frames whose image is a single value
        self.frame_log = FrameLog()
        self.start = time.perf_counter()

    # ----------------------------------------------------------------------------------- set-up
    @property
    def mapper(self):
        """The Gaussian map (`mapping.mapper.Mapper`); None when mapping is off."""
        return None if self.follower is None else self.follower.mapper

    @property
    def fused(self) -> dict:
        """Keyframe id -> its proxy depth as the outputs keep it (`KeptProxy`)."""
        return {} if self.follower is None else self.follower.fused

    @property
    def num_gaussians(self) -> int:
        return 0 if self.follower is None else self.follower.num_gaussians

    @property
    def timings(self) -> dict[str, float]:
        """Seconds per stage so far."""
        return self.timer.totals()

    def _make_backend(self, cfg):
        """None when disabled, and when poses are given: loop closure and global BA would move them."""
        b = cfg["backend"]
        if self.given_poses is not None or not (b["loop"] or b["global_ba"]):
            return None
        from fgslam.backend import Backend, BackendSettings
        return Backend(self.tracker.graph, self.flow, BackendSettings.from_config(b), self.plugins, self.lock,
                       border=self.cfg["tracking"]["flow_border"])

    # -------------------------------------------------------------------------------- streaming
    def process_frames(self, frames: Iterable[Frame] | None = None, total: int | None = None) -> None:
        """Track every frame of `frames` (default: the dataset's, in order); see `track_frames`."""
        for _ in self.track_frames(frames, total):
            pass

    def track_frames(self, frames: Iterable[Frame] | None = None, total: int | None = None) -> Iterator[Frame]:
        """Track each frame of `frames` in turn and yield it once it is tracked. `frames`: the dataset's `Frame`s
        (each `index` its dataset index; fewer when a realtime source drops some: fgslam/realtime.py), default all
        in order; `total` how many the source holds, None when it cannot know (a live source: fgslam/live.py)."""
        if frames is None:
            frames, total = (self.dataset[i] for i in range(len(self.dataset))), len(self.dataset)
        frames = iter(frames)
        with tqdm(total=total, unit="frame", desc="slam", disable=not self.progress) as bar:
            while True:
                following = self.frames_done + len(self.dropped) + 1     # 1-based: the frame read next
                if total is None or following <= total:     # after the last frame, the next stage checks
                    STOP.at(f"{'frame loop' if self.tracker.initialised else 'warm-up'}, frame {following}"
                            + ("" if total is None else f" of {total}"))
                since, stages = time.perf_counter(), self.timer.totals()
                frame = self.timer.timed("loading", next, frames, None)
                if frame is None:
                    return
                self._process_frame(frame)
                self.frame_log.record(time.perf_counter() - since, stages, self.timer.totals(),
                                      len(self.tracker.graph.keyframes), self.num_gaussians)
                bar.update()
                bar.set_postfix(kf=len(self.tracker.graph.keyframes), gauss=self.num_gaussians, refresh=False)
                yield frame

    def _process_frame(self, frame: Frame) -> None:
        """Track `frame`; a new keyframe runs the backend and the mapping it makes due."""
        if not np.ptp(frame.image):
            self.uninformative.append(frame.index)
            LOG.warning("frame %d (timestamp %.6f) is one value everywhere (a black or dropped frame): it carries no "
                        "information, and it is counted in metrics.json (uninformative_frames)", frame.index,
                        frame.timestamp)
        before = len(self.tracker.graph.keyframes)
        # Tracking's linear algebra is many tiny problems: one BLAS thread is faster (run.py).
        with self.lock, threadpool_limits(limits=1, user_api="blas"):
            self.timer.timed("tracking", self.tracker.track, frame)
        self.frames_done += 1
        if len(self.tracker.graph.keyframes) > before:
            LOG.debug("keyframe %d: frame %d", before, frame.index, extra={"console": False})
            self._on_new_keyframe()
            if self.recorder is not None:
                loops = self.backend.loop_pairs if self.backend is not None else ()
                self.timer.timed("viz", self.recorder.keyframe_added, frame, self.tracker.graph, loops)

    def _on_new_keyframe(self) -> None:
        release_freed()                  # the transients of the frames since the last keyframe
        if self.backend is not None:
            self._run_backend(self.backend.maybe_run, len(self.tracker.graph.keyframes))
        if self.follower is not None and self.tracker.initialised:
            self.follower.keyframes_added(len(self.tracker.graph.keyframes))

    def _run_backend(self, call, *args):
        """`call(*args)` (a backend run), between the `on_backend` observer's two looks at the map."""
        follower = self.follower
        observe = self.on_backend is not None and follower is not None and bool(follower.mapped)
        if observe:
            follower.follow()
            self.on_backend(BackendEvent("before"))
        update = self.timer.timed("backend", call, *args)     # its writes to the graph take self.lock
        if update is not None:
            self.last_update = update
            LOG.debug("backend update: %d keyframes moved", len(update.poses), extra={"console": False})
        if observe and update is not None and any(k in follower.mapped for k in update.poses):
            since = time.perf_counter()
            refitted = follower.follow()
            self.on_backend(BackendEvent("after", update, tuple(refitted), time.perf_counter() - since))
        return update

    # ----------------------------------------------------------------------------------- ending
    def finish(self) -> None:
        """`complete`, then write the run directory (`run_info.json` status complete)."""
        from fgslam.outputs import write_outputs

        if self.run_dir is None:
            raise RuntimeError("Session.finish: no run directory to write (Session(run_dir=None)); use complete()")
        result = self.complete()
        if self.recorder is not None:
            with stage("recording", self.progress):
                self.timer.timed("viz", self.recorder.final, result, self.dataset)
        self.info = self.timer.timed("exports", write_outputs, self, result, {"status": COMPLETE})

    def write_partial(self, status: dict) -> None:
        """After an interrupt or a failure: what is finished so far (trajectory of the frames tracked, map,
        proxy depths, recording) and `run_info.json` with `status`. Never raises: a part that cannot be
        written is logged and the others are still written."""
        from fgslam.outputs import write_partial

        self.stop_mapping()
        if self.info is not None:       # everything was written: only the evaluation did not end
            self.info = write_partial(self, None, status, outputs=False)
            return
        result = self.result
        if result is None and self.frames_done:
            try:
                result = self.tracker.result()
            except Exception:
                LOG.error("the trajectory so far could not be computed", exc_info=True)
        self.info = write_partial(self, result, status)

    def stop_mapping(self) -> None:
        """End the mapping thread after its current step (a stop request) or job (a failure elsewhere)."""
        if self.follower is not None:
            self.follower.stop()

    def complete(self):
        """Final global BA, remaining keyframes, refinement; returns the `TrackingResult` (also
        `self.result`)."""
        if self.frames_done == 0:
            raise RuntimeError("no frame was processed; nothing to write")
        if self.cfg["pipeline"]["realtime"]:
            report_dropped(self.dropped, self.frames_done + len(self.dropped))
        if self.follower is not None:
            self.follower.queue_remaining()
        if self.backend is not None:
            with stage("final BA", self.progress) as s:
                update = self._run_backend(self.backend.finish)
                s.note(f"{len(update.poses) if update is not None else 0} keyframes moved")
        if self.follower is not None:
            self.follower.finish(self.progress)
        with stage("non-keyframe poses", self.progress):
            self.result = self.timer.timed("tracking", self.tracker.result)
        return self.result
