"""One SLAM session: the streaming loop over the frontend, the backend, the map and the recording.

`fgslam run` (`pipeline.run`: `Session(...)`, `process_frames()`, `finish()`), `fgslam.stream(cfg, source)`
(fgslam/live/run.py: each frame's pose as soon as it is tracked) and `stream(cfg, dataset)` here (the same run to
its end, no run directory) all run this loop. `track_frames()` feeds each frame (a dataset's, or what a realtime
source delivers: fgslam/live/realtime.py) to the `Frontend` (frontend.py); each new keyframe runs the `Backend`
(none when `tracking.source` gives the poses) and goes to the `MapFollower` (map_follower.py), which maps
it and keeps the map following the keyframe graph (fgslam/graph). `finish()` runs the final global BA, the last
mapping and refinement, then writes the recording (fgslam/viz/recorder.py) and the outputs (fgslam/rundir/outputs.py,
from `record()`); after a stop request (fgslam/runtime/stop.py) or a failure `write_partial()` writes what is finished.
An `on_backend` observer sees the map in step with the geometry around every backend update (`BackendEvent`).
"""
from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from fgslam.backend.settings import BackendSettings
from fgslam.console import LOG, stage
from fgslam.live.realtime import dataset_frames, report_dropped
from fgslam.rundir import COMPLETE
from fgslam.runtime.heap import limit_heaps, release_freed
from fgslam.runtime.profiling import FrameLog, StageTimes
from fgslam.runtime.stop import STOP
from fgslam.session.frontend import Frontend
from fgslam.session.map_follower import BackendEvent, MapFollower, make_mapper
from fgslam.settings import settings_from
from fgslam.settings.sections import PipelineSettings
from fgslam.viz.recorder import make_recorder

if TYPE_CHECKING:
    from fgslam.backend import BackendUpdate
    from fgslam.data.base import Frame
    from fgslam.rundir.outputs import RunRecord


def stream(cfg: dict, dataset, progress: bool = False, flow=None, prior=None, plugins=()) -> Session:
    """`dataset` through the whole streaming loop as `cfg` configures it (tracking, backend and, with
    `mapping.enabled`, the map), closed with the final stages but without writing a run directory:
    the library form of `fgslam run`, for benchmarks and tests. `session.result` is the trajectory.
    `fgslam.stream` (fgslam/live/run.py) is the same run giving each frame's pose as soon as it is tracked."""
    from fgslam.tracking.self_calibration import calibrate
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
        `flow`, `prior` and `plugins` go to the `Frontend`; without a `run_dir` nothing is logged or cached
        (`finish` needs one, `complete` does not). `intrinsics`: how the camera's intrinsics were obtained
        (fgslam/tracking/self_calibration.py; `run_info.json` keeps it); the dataset's camera must not be a guess."""
        limit_heaps()                    # before the mapping thread and the workers start allocating
        self.cfg, self.dataset, self.progress = cfg, dataset, progress
        self.run_dir = Path(run_dir) if run_dir is not None else None
        if dataset.camera.estimated:
            raise ValueError("Session: the dataset's intrinsics are a guess (data.intrinsics: auto); estimate them "
                             "first (fgslam.tracking.self_calibration.calibrate)")
        self.pipeline = settings_from(cfg["pipeline"], PipelineSettings, "pipeline")
        self.intrinsics_record = intrinsics
        self.frontend = Frontend(cfg, dataset, run_dir, flow=flow, prior=prior, plugins=plugins)
        self.tracker, self.graph = self.frontend.tracker, self.frontend.graph
        self.lock = threading.RLock()   # the keyframe graph, shared with the mapping thread
        self.timer = StageTimes(self.lock)
        self.recorder = None if self.run_dir is None else \
            make_recorder(cfg, self.run_dir, dataset.camera, self.timer.totals)
        self.mapper = make_mapper(cfg)
        if on_backend is not None and self.pipeline.mode == "async" and self.mapper is not None:
            raise ValueError("Session(on_backend=...) needs pipeline.mode: sequential (the map belongs to the "
                             "mapping thread in async mode)")
        self.follower = None if self.mapper is None else MapFollower(
            self.mapper, self.graph, cfg, dataset, self.frontend.prior, self.lock, self.timer, self.recorder)
        self.backend = self._make_backend(settings_from(cfg["backend"], BackendSettings, "backend"))
        self.on_backend = on_backend
        self.last_update: BackendUpdate | None = None      # the newest backend update
        self.result = None                                 # TrackingResult, once complete() has run
        self.info: dict | None = None                      # run_info.json, once finish() has written it
        self.dropped: list[int] = []                       # frames a realtime source had to drop (live/realtime.py)
        self.frame_log = FrameLog()
        self.start = time.perf_counter()

    def _make_backend(self, b: BackendSettings):
        """None when disabled, and when poses are given: loop closure and global BA would move them."""
        frontend = self.frontend
        if frontend.given_poses is not None or not (b.loop or b.global_ba):
            return None
        from fgslam.backend import Backend
        return Backend(self.graph, frontend.flow, b, frontend.plugins, self.lock,
                       border=frontend.settings.flow_border)

    @property
    def num_gaussians(self) -> int:
        return 0 if self.mapper is None else self.mapper.num_gaussians

    @property
    def frames_done(self) -> int:
        return self.frontend.frames_done

    # -------------------------------------------------------------------------------- streaming
    def process_frames(self, frames: Iterable[Frame] | None = None, total: int | None = None) -> None:
        """Track every frame of `frames` (default: the dataset's, in order); see `track_frames`."""
        for _ in self.track_frames(frames, total):
            pass

    def track_frames(self, frames: Iterable[Frame] | None = None, total: int | None = None) -> Iterator[Frame]:
        """Track each frame of `frames` in turn and yield it once it is tracked. `frames`: the dataset's `Frame`s
        (each `index` its dataset index; fewer when a realtime source drops some: fgslam/live/realtime.py), default all
        in order; `total` how many the source holds, None when it cannot know (a live source: fgslam/live/run.py)."""
        if frames is None:
            frames, total = (self.dataset[i] for i in range(len(self.dataset))), len(self.dataset)
        frames, keyframes = iter(frames), self.graph.keyframes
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
                added = self.frontend.track(frame, self.lock, self.timer)
                if added:
                    LOG.debug("keyframe %d: frame %d", added[0], frame.index, extra={"console": False})
                    self._on_new_keyframe(frame)
                self.frame_log.record(time.perf_counter() - since, stages, self.timer.totals(), len(keyframes),
                                      self.num_gaussians)
                bar.update()
                bar.set_postfix(kf=len(keyframes), gauss=self.num_gaussians, refresh=False)
                yield frame

    def _on_new_keyframe(self, frame: Frame) -> None:
        """The backend's run and the mapping the new keyframe makes due, then the recording's look at it."""
        release_freed()                  # the transients of the frames since the last keyframe
        count = len(self.graph.keyframes)
        if self.backend is not None:
            self._run_backend(self.backend.maybe_run, count)
        if self.follower is not None and self.tracker.initialised:
            self.follower.keyframes_added(count)
        if self.recorder is not None:
            loops = self.backend.loop_pairs if self.backend is not None else ()
            self.timer.timed("viz", self.recorder.keyframe_added, frame, self.graph, loops)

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
    def complete(self):
        """Final global BA, remaining keyframes, refinement; returns the `TrackingResult` (also
        `self.result`)."""
        if self.frames_done == 0:
            raise RuntimeError("no frame was processed; nothing to write")
        if self.pipeline.realtime:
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

    def finish(self) -> None:
        """`complete`, then write the run directory (`run_info.json` status complete)."""
        from fgslam.rundir.outputs import write_outputs

        if self.run_dir is None:
            raise RuntimeError("Session.finish: no run directory to write (Session(run_dir=None)); use complete()")
        result = self.complete()
        if self.recorder is not None:
            with stage("recording", self.progress):
                self.timer.timed("viz", self.recorder.final, result, self.dataset)
        self.info = self.timer.timed("exports", write_outputs, self.record(), result, {"status": COMPLETE})

    def write_partial(self, status: dict) -> None:
        """After an interrupt or a failure: what is finished so far (trajectory of the frames tracked, map,
        proxy depths, recording) and `run_info.json` with `status`. Never raises: a part that cannot be
        written is logged and the others are still written."""
        from fgslam.rundir.outputs import write_partial

        self.stop_mapping()
        if self.info is not None:       # everything was written: only the evaluation did not end
            self.info = write_partial(self.record(), None, status, outputs=False)
            return
        result = self.result
        if result is None and self.frames_done:
            try:
                result = self.tracker.result()
            except Exception:
                LOG.error("the trajectory so far could not be computed", exc_info=True)
        self.info = write_partial(self.record(), result, status)

    def stop_mapping(self) -> None:
        """End the mapping thread after its current step (a stop request) or job (a failure elsewhere)."""
        if self.follower is not None:
            self.follower.stop()

    def record(self) -> RunRecord:
        """What the outputs are written from, as the run stands now."""
        from fgslam.rundir.outputs import RunRecord

        backend = self.backend.metrics() if self.backend is not None else {}
        follower, frontend = self.follower, self.frontend
        return RunRecord(
            run_dir=self.run_dir, progress=self.progress, timestamps=self.dataset.timestamps,
            camera=self.dataset.camera, mapper=self.mapper, fused={} if follower is None else follower.fused,
            close_recording=None if self.recorder is None else self.recorder.close, start=self.start,
            frames_done=self.frames_done, frames_total=len(self.dataset), dropped=list(self.dropped),
            keyframe_frames=[kf.frame for kf in self.graph.keyframes], timings=self.timer.totals(),
            rejected_updates=int(self.tracker.rejected) + int(backend.get("rejected_updates", 0)),
            uninformative=list(frontend.uninformative), backend=backend,
            mono_simulated=bool(getattr(frontend.prior, "simulated", False)), intrinsics=self.intrinsics_record,
            frame_log=self.frame_log)
