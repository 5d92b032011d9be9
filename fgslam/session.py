"""One SLAM session: the streaming loop, and the state shared by tracking, backend, fusion and mapping.

There is one loop: `fgslam run` (`pipeline.run`: `Session(...)`, `process_frames()`, `finish()`), the
per-frame library form `fgslam.stream(cfg, source)` (fgslam/live.py: a pose as soon as each frame is tracked,
from a dataset, a camera or any iterator) and `stream(cfg, dataset)` here (the same run to its end: benchmarks,
tests; no run directory) all run it.

`Session.track_frames()` feeds each frame it is given (a dataset's in order, or what a realtime source
delivers: fgslam/realtime.py) to the tracker (`PosedTracker`, and no backend, when
`tracking.source` gives the poses: fgslam/data/pose_source.py). A keyframe is mapped once the
keyframes its fusion neighbours need (the largest positive offset in `fusion.neighbours`) exist,
or at the end. Before each mapping step, every mapped keyframe that the frontend window or the
backend has moved is deformed in the map (`Mapper.update_keyframes`), so the map follows the
geometry. `finish()` runs the final global BA, maps what is left, refines, and writes outputs;
after a stop request (fgslam/stop.py: checked before every frame and every mapping step) or a failure,
`write_partial()` writes what is finished instead.
An `on_backend` observer sees the map in step with the geometry right before and right after every
backend update (`BackendEvent`): how the map's alignment through loop closures is measured.
"""
from __future__ import annotations

import copy
import dataclasses
import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from fgslam.backend.settings import BackendSettings
from fgslam.console import LOG, stage
from fgslam.data.pose_source import given_poses
from fgslam.errors import one_line
from fgslam.fusion import FusedDepth, FusionSettings, proxy_depths
from fgslam.geometry import rotation_angle_deg
from fgslam.heap import limit_heaps, release_freed
from fgslam.profiling import FrameLog
from fgslam.realtime import dataset_frames, report_dropped
from fgslam.rundir import COMPLETE
from fgslam.sections import PipelineSettings
from fgslam.settings import settings_from
from fgslam.stop import STOP, Interrupted
from fgslam.tracking.posed import PosedTracker
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker
from fgslam.viz import make_logger
from mapping.config import MapperConfig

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


@dataclass
class KeptProxy:
    """What the outputs read of a keyframe's fusion, kept for every keyframe until the run is written: the
    proxy depth and the multi-view weight, both float16 (the precision `proxy_depth/*.npy` is written in).
    The rest of a `FusedDepth` (the count and both input depths, full resolution) is not kept: it was the
    largest per-keyframe memory of a run."""
    depth: np.ndarray
    w_mv: np.ndarray


@dataclass
class MappedKeyframe:
    """What the map was built from for one keyframe: compared with the graph to detect updates."""

    pose: np.ndarray
    median_disparity: float


class MappingWorker:
    """Runs `fn(kf_ids)` on one background thread, in submission order (`pipeline.mode: async`).

    Tracking goes on while the map is optimised, as in the paper's two threads; an exception in
    the worker is re-raised in the caller at the next `submit` or at `close`. After a stop request
    (`fgslam.stop`) the job in progress ends at its next step and the queued ones are dropped: the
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
        tracking = settings_from(cfg["tracking"], TrackerSettings, "tracking")
        self.given_poses = given_poses(tracking, dataset)     # None: SLAM estimates the poses
        self.prior = prior if prior is not None else prior_from_config(cfg, run_dir)
        self.flow = flow if flow is not None else make_flow_from_config(tracking, device=cfg["device"])
        self.plugins = load_plugins([*cfg["graph"]["plugins"], *plugins], RunView(cfg, dataset, tracking.stride))
        if self.plugins:
            LOG.info("graph plug-ins: %s", ", ".join(self.plugins.labels))
        if self.given_poses is None:
            self.tracker = Tracker(self.intrinsics, tracking, self.flow, prior=self.prior, plugins=self.plugins)
        else:
            self.tracker = PosedTracker(self.intrinsics, tracking, self.flow, self.given_poses, prior=self.prior,
                                        plugins=self.plugins)
        self.stride = tracking.stride
        self.fusion = settings_from(cfg["fusion"], FusionSettings, "fusion")
        self.lag = max([0] + [o for o in self.fusion.neighbours if o > 0])
        mapping = settings_from(cfg["mapping"], MapperConfig, "mapping")
        self.mapper = self._make_mapper(mapping, cfg) if mapping.enabled else None
        self.lock = threading.RLock()   # the tracker's geometry, shared with the mapping thread
        self.backend_settings = settings_from(cfg["backend"], BackendSettings, "backend")
        self.backend = self._make_backend(tracking)
        self.mapped: dict[int, MappedKeyframe] = {}
        self.fused: dict[int, KeptProxy] = {}
        self.timings: dict[str, float] = {}
        self.viz = make_logger(cfg, self.run_dir, self.camera) if self.run_dir is not None else None
        self.last_update: BackendUpdate | None = None      # the newest backend update
        self.result = None                                 # TrackingResult, once complete() has run
        self.info: dict | None = None                      # run_info.json, once finish() has written it
        self.frames_done = 0                               # frames tracked
        self.dropped: list[int] = []                       # frames a realtime source had to drop (fgslam/realtime.py)
        self.uninformative: list[int] = []                 # frames whose image is a single value
        self.frame_log = FrameLog()
        self.start = time.perf_counter()
        self.submitted: set[int] = set()
        self.pipeline = settings_from(cfg["pipeline"], PipelineSettings, "pipeline")
        self.worker = MappingWorker(self._map) if self.pipeline.mode == "async" and self.mapper is not None else None
        if on_backend is not None and self.worker is not None:
            raise ValueError("Session(on_backend=...) needs pipeline.mode: sequential (the map belongs to the "
                             "mapping thread in async mode)")
        self.on_backend = on_backend

    # ----------------------------------------------------------------------------------- set-up
    def _make_mapper(self, mapping: MapperConfig, cfg: dict):
        from mapping.mapper import Mapper
        if cfg["device"] == "cuda" and mapping.backend == "cpu":
            mapping = dataclasses.replace(mapping, backend="gsplat")
        return Mapper(mapping, seed=cfg["seed"])

    def _make_backend(self, tracking: TrackerSettings):
        """None when disabled, and when poses are given: loop closure and global BA would move them."""
        b = self.backend_settings
        if self.given_poses is not None or not (b.loop or b.global_ba):
            return None
        from fgslam.backend import Backend
        return Backend(self.tracker.graph, self.flow, b, self.plugins, self.lock, border=tracking.flow_border)

    def _timed(self, stage: str, fn, *args):
        since = time.perf_counter()
        try:
            return fn(*args)
        finally:
            with self.lock:
                self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - since

    def _timings_now(self) -> dict[str, float]:
        """A copy of the stage totals, taken under the lock the mapping thread adds to them under."""
        with self.lock:
            return dict(self.timings)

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
                since, stages = time.perf_counter(), self._timings_now()
                frame = self._timed("loading", next, frames, None)
                if frame is None:
                    return
                self._process_frame(frame)
                self.frame_log.record(time.perf_counter() - since, stages, self._timings_now(),
                                      len(self.tracker.graph.keyframes), self._num_gaussians())
                bar.update()
                bar.set_postfix(kf=len(self.tracker.graph.keyframes), gauss=self._num_gaussians(), refresh=False)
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
            self._timed("tracking", self.tracker.track, frame)
        self.frames_done += 1
        if len(self.tracker.graph.keyframes) > before:
            LOG.debug("keyframe %d: frame %d", before, frame.index, extra={"console": False})
            self._on_new_keyframe()
            if self.viz is not None:
                self._timed("viz", self._log_keyframe_state, frame.index, frame)

    def _on_new_keyframe(self) -> None:
        release_freed()                  # the transients of the frames since the last keyframe
        if self.backend is not None:
            self._run_backend(self.backend.maybe_run, len(self.tracker.graph.keyframes))
        if self.mapper is None or not self.tracker.initialised:
            return
        count = len(self.tracker.graph.keyframes)
        ready = [k for k in range(count) if k not in self.submitted and k + self.lag < count]
        if ready:
            self._submit(ready)

    def _run_backend(self, call, *args):
        """`call(*args)` (a backend run), between the `on_backend` observer's two looks at the map."""
        observe = self.on_backend is not None and bool(self.mapped)
        if observe:
            self._timed("deformation", self._follow_geometry)
            self.on_backend(BackendEvent("before"))
        update = self._timed("backend", call, *args)     # its writes to the graph take self.lock
        if update is not None:
            self.last_update = update
            LOG.debug("backend update: %d keyframes moved", len(update.poses), extra={"console": False})
        if observe and update is not None and any(k in self.mapped for k in update.poses):
            since = time.perf_counter()
            refitted = self._timed("deformation", self._follow_geometry)
            self.on_backend(BackendEvent("after", update, tuple(refitted), time.perf_counter() - since))
        return update

    def _submit(self, kf_ids: list[int]) -> None:
        self.submitted.update(kf_ids)
        if self.worker is not None:
            self.worker.submit(kf_ids)
        else:
            self._map(kf_ids)

    def _map(self, kf_ids: list[int]) -> None:
        """Deform for moved keyframes, then add and optimise each new one (either thread)."""
        self._timed("deformation", self._follow_geometry)
        for k in kf_ids:
            with self.lock:
                fused = self._timed("fusion", self._fuse, k)
                kf = self.tracker.graph.keyframes[k]
                image = torch.from_numpy(kf.pixels).permute(2, 0, 1)    # shares the tracker's 8-bit keyframe image
                pose, median = kf.pose.copy(), float(np.median(kf.disparity))
            self._timed("mapping", self.mapper.add_keyframe, k, image, torch.from_numpy(fused.depth),
                        pose, self.intrinsics)
            self.mapped[k] = MappedKeyframe(pose, median)
            self._timed("mapping", self.mapper.optimize, None, STOP.check)
            release_freed()              # its renders and gradients
            if self.viz is not None:
                self._timed("viz", self.viz.keyframe, kf.frame, kf.image, fused, fused.mono_depth)
                self._timed("viz", self._log_map, kf.frame, pose)

    def _follow_geometry(self) -> list[int]:
        """Deform the map for every mapped keyframe whose pose or depth scale has changed, then re-fit
        the views that an update bent (`Mapper.refit` says why deformation alone cannot keep them);
        returns the keyframes re-fitted."""
        poses, ratios = {}, {}
        with self.lock:
            bent = self._collect_changes(poses, ratios)
        if poses or ratios:
            self.mapper.update_keyframes(poses, ratios)
        steps = self.backend_settings.refit_steps
        if not (bent and steps):
            return []
        self._timed("refit", self.mapper.refit, bent, steps, STOP.check)
        return bent

    def _collect_changes(self, poses: dict, ratios: dict) -> list[int]:
        """Fill `poses` / `ratios` with each mapped keyframe's change since its last deformation; return
        the keyframes the change bent: rotated by more than `backend.refit_rotation_deg`, or whose centre
        or depth moved by more than `backend.refit_shift` of its median depth beyond the common rescaling
        (a global BA renormalises the world scale about the origin, which deformation follows exactly; a
        keyframe's own depth change moves its Gaussians along its rays, away from where others see them)."""
        previous = dict(self.mapped)
        for k, state in previous.items():
            kf = self.tracker.graph.keyframes[k]
            if not np.allclose(kf.pose, state.pose, atol=1e-7):
                poses[k] = kf.pose.copy()
            median = float(np.median(kf.disparity))
            ratio = state.median_disparity / median if median > 0 else 1.0
            if abs(ratio - 1.0) > 1e-6:
                ratios[k] = ratio
            self.mapped[k] = MappedKeyframe(kf.pose.copy(), median)
        if not (poses or ratios):
            return []
        b = self.backend_settings
        scale = float(np.median([ratios.get(k, 1.0) for k in previous]))
        bent = []
        for k in sorted(set(poses) | set(ratios)):
            old, new = previous[k], self.mapped[k]
            angle = float(rotation_angle_deg(new.pose[:3, :3] @ old.pose[:3, :3].T))
            shift = float(np.linalg.norm(new.pose[:3, 3] - scale * old.pose[:3, 3])) * new.median_disparity
            depth = abs(ratios.get(k, 1.0) / scale - 1.0)
            if angle > b.refit_rotation_deg or max(shift, depth) > b.refit_shift:
                bent.append(k)
        return bent

    def _fuse(self, k: int) -> FusedDepth:
        """Proxy depth of keyframe k from the current geometry (mapping resolution)."""
        kf = self.tracker.graph.keyframes[k]
        frame = self.dataset[kf.frame] if self.prior is not None else None
        fused = proxy_depths(self.tracker.graph, k, self.fusion, self.stride, self.camera, self.prior,
                             frame)[self.fusion.mode]
        self.fused[k] = KeptProxy(fused.depth.astype(np.float16), fused.w_mv.astype(np.float16))
        return fused

    def _log_keyframe_state(self, index: int, frame) -> None:
        graph = self.tracker.graph
        centres = graph.poses[:, :3, 3]
        self.viz.frame(index, graph.keyframes[-1].pose, frame.image)
        self.viz.trajectory(index, centres)
        loops = self.backend.loop_pairs if self.backend is not None else ()
        self.viz.graph(index, centres, sorted(graph.edges), loops)
        self.viz.timings(index, self._timings_now())

    def _log_map(self, frame_index: int, pose: np.ndarray) -> None:
        """The Gaussians after a mapping step (called from the thread that owns the mapper)."""
        with torch.no_grad():
            g = self.mapper.model.activated()
            gaussians = [t.numpy() for t in (g.means, g.scales, g.quats, g.opacities)]
            colors = self.mapper.model.colors(torch.from_numpy(pose[:3, 3]).float()).numpy()
        self.viz.map(frame_index, *gaussians, colors)

    def _num_gaussians(self) -> int:
        return 0 if self.mapper is None else self.mapper.num_gaussians

    # ----------------------------------------------------------------------------------- ending
    def finish(self) -> None:
        """`complete`, then write the run directory (`run_info.json` status complete)."""
        from fgslam.outputs import write_outputs

        if self.run_dir is None:
            raise RuntimeError("Session.finish: no run directory to write (Session(run_dir=None)); use complete()")
        result = self.complete()
        if self.viz is not None:
            with stage("recording", self.progress):
                self._timed("viz", self._log_final, result)
        self.info = self._timed("exports", write_outputs, self, result, {"status": COMPLETE})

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
        if self.worker is not None:
            self.worker.close(cancel=True)

    def complete(self):
        """Final global BA, remaining keyframes, refinement; returns the `TrackingResult` (also
        `self.result`)."""
        if self.frames_done == 0:
            raise RuntimeError("no frame was processed; nothing to write")
        if self.pipeline.realtime:
            report_dropped(self.dropped, self.frames_done + len(self.dropped))
        remaining = [] if self.mapper is None else \
            [k for k in range(len(self.tracker.graph.keyframes)) if k not in self.submitted]
        if self.worker is not None:         # mapped while the final BA runs, deformed after it
            for k in remaining:
                self._submit([k])
        if self.backend is not None:
            with stage("final BA", self.progress) as s:
                update = self._run_backend(self.backend.finish)
                s.note(f"{len(update.poses) if update is not None else 0} keyframes moved")
        fused = []
        if self.worker is not None:
            # The final geometry's proxy depths read the graph only: they are fused while the queue drains.
            fused = self._fuse_final(sorted(self.submitted))
            with stage("mapping the last keyframes", self.progress, self.worker.pending, "job") as s:
                self.worker.close(on_done=s.step)
        elif remaining:
            self.submitted.update(remaining)
            with stage("mapping the last keyframes", self.progress, len(remaining), "kf") as s:
                for k in s.each(remaining):
                    self._map([k])
        if self.mapper is not None:
            with stage("deformation", self.progress) as s:
                refitted = self._timed("deformation", self._follow_geometry)
                s.note(f"{len(refitted)} keyframes re-fitted")
            done = set(fused)
            self._fuse_final([k for k in self.mapped if k not in done])
            with stage("refinement", self.progress, self.mapper.config.final_iters) as s:
                loss = self._timed("refinement", self.mapper.finalize, None, s.step)
                s.note(f"loss {loss:.4f}, {self.mapper.num_gaussians} Gaussians")
        with stage("non-keyframe poses", self.progress):
            self.result = self._timed("tracking", self.tracker.result)
        return self.result

    def _fuse_final(self, kf_ids: list[int]) -> list[int]:
        """Proxy depths of `kf_ids` from the final geometry (the ones the outputs keep); returns `kf_ids`."""
        if kf_ids:
            with stage("fusion", self.progress, len(kf_ids), "kf") as s:
                for k in s.each(kf_ids):
                    with self.lock:
                        self._timed("fusion", self._fuse, k)
        return kf_ids

    def _log_final(self, result) -> None:
        """The whole trajectory (and GT, Sim(3)-aligned onto the estimate) at the last frame."""
        last = len(self.dataset) - 1
        gt = self.dataset.gt_poses()
        gt_positions = None
        if gt is not None:
            from fgslam.eval.trajectory import align_trajectories
            known = np.isfinite(gt).all(axis=(1, 2))    # associated by timestamp: frames dropped find no pair
            if known.sum() >= 3:
                try:
                    aligned = align_trajectories((self.dataset.timestamps[known], gt[known]),
                                                 (result.timestamps, result.poses))
                    gt_positions = aligned.est_poses[:, :3, 3]
                except ValueError:
                    gt_positions = None
        self.viz.trajectory(last, result.poses[:, :3, 3], gt_positions)
        self.viz.timings(last, self._timings_now())
        self.viz.close()
