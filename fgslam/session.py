"""One SLAM session: the streaming state shared by tracking, backend, fusion and mapping.

`Session.process_frames()` feeds every frame to the tracker. A keyframe is mapped once the
keyframes its fusion neighbours need (the largest positive offset in `fusion.neighbours`) exist,
or at the end. Before each mapping step, every mapped keyframe that the frontend window or the
backend has moved is deformed in the map (`Mapper.update_keyframes`), so the map follows the
geometry. `finish()` runs the final global BA, maps what is left, refines, and writes outputs.
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from fgslam.fusion import FusedDepth, proxy_depths
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker
from fgslam.viz import make_logger


@dataclass
class MappedKeyframe:
    """What the map was built from for one keyframe: compared with the graph to detect updates."""

    pose: np.ndarray
    median_disparity: float


class MappingWorker:
    """Runs `fn(kf_ids)` on one background thread, in submission order (`pipeline.mode: async`).

    Tracking goes on while the map is optimised, as in the paper's two threads; an exception in
    the worker is re-raised in the caller at the next `submit` or at `close`.
    """

    def __init__(self, fn):
        self.fn, self.jobs, self.error = fn, queue.Queue(), None
        self.thread = threading.Thread(target=self._loop, name="mapping", daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while (ids := self.jobs.get()) is not None:
            if self.error is None:
                try:
                    self.fn(ids)
                except BaseException as exc:  # surfaced in the caller's thread
                    self.error = exc

    def _raise(self) -> None:
        if self.error is not None:
            raise RuntimeError("the mapping thread failed") from self.error

    def submit(self, ids: list[int]) -> None:
        self._raise()
        self.jobs.put(ids)

    def close(self) -> None:
        self.jobs.put(None)
        self.thread.join()
        self._raise()


class Session:
    def __init__(self, cfg: dict, dataset, run_dir: Path, progress: bool = True):
        from fgslam.flow import make_flow_from_config
        from fgslam.priors import prior_from_config

        self.cfg, self.dataset, self.run_dir, self.progress = cfg, dataset, Path(run_dir), progress
        self.camera = dataset.camera
        self.intrinsics = tuple(float(v) for v in self.camera.intrinsics)
        t = cfg["tracking"]
        if t["source"] != "slam":
            raise NotImplementedError(f"tracking.source={t['source']!r}: mapping from given poses is not built yet; "
                                      "only tracking.source=slam runs")
        self.prior = prior_from_config(cfg, run_dir)
        self.flow = make_flow_from_config(t, device=cfg["device"])
        self.tracker = Tracker(self.intrinsics, TrackerSettings.from_config(t), self.flow, prior=self.prior)
        self.stride = t["stride"]
        self.fusion_cfg = cfg["fusion"]
        self.lag = max([0] + [o for o in self.fusion_cfg["neighbours"] if o > 0])
        self.mapper = self._make_mapper(cfg) if cfg["mapping"]["enabled"] else None
        self.backend = self._make_backend(cfg)
        self.mapped: dict[int, MappedKeyframe] = {}
        self.fused: dict[int, FusedDepth] = {}
        self.timings: dict[str, float] = {}
        self.viz = make_logger(cfg, self.run_dir, self.camera)
        self.frames_done = 0
        self.start = time.perf_counter()
        self.lock = threading.RLock()   # the tracker's geometry, shared with the mapping thread
        self.submitted: set[int] = set()
        mode = cfg["pipeline"]["mode"]
        if mode not in ("sequential", "async"):
            raise ValueError(f"pipeline.mode must be sequential or async, got {mode!r}")
        self.worker = MappingWorker(self._map) if mode == "async" and self.mapper is not None else None

    # ----------------------------------------------------------------------------------- set-up
    def _make_mapper(self, cfg):
        from mapping.mapper import Mapper
        section = dict(cfg["mapping"])
        if cfg["device"] == "cuda" and section["backend"] == "cpu":
            section["backend"] = "gsplat"
        return Mapper(section, seed=cfg["seed"])

    def _make_backend(self, cfg):
        b = cfg["backend"]
        if not (b["loop"] or b["global_ba"]):
            return None
        from fgslam.backend import Backend, BackendSettings
        return Backend(self.tracker.graph, self.flow, BackendSettings.from_config(b))

    def _timed(self, stage: str, fn, *args):
        since = time.perf_counter()
        try:
            return fn(*args)
        finally:
            with self.lock:
                self.timings[stage] = self.timings.get(stage, 0.0) + time.perf_counter() - since

    # -------------------------------------------------------------------------------- streaming
    def process_frames(self) -> None:
        bar = tqdm(range(len(self.dataset)), unit="frame", desc="slam", disable=not self.progress)
        for index in bar:
            frame = self._timed("loading", self.dataset.__getitem__, index)
            before = len(self.tracker.graph.keyframes)
            # Tracking's linear algebra is many tiny problems: one BLAS thread is faster (run.py).
            with self.lock, threadpool_limits(limits=1, user_api="blas"):
                self._timed("tracking", self.tracker.track, frame)
            self.frames_done = index + 1
            if len(self.tracker.graph.keyframes) > before:
                self._on_new_keyframe()
                if self.viz is not None:
                    self._timed("viz", self._log_keyframe_state, index, frame)
            bar.set_postfix(kf=len(self.tracker.graph.keyframes), gauss=self._num_gaussians(), refresh=False)

    def _on_new_keyframe(self) -> None:
        if self.backend is not None:
            with self.lock:   # the backend writes poses and depths back into the tracker's graph
                self._timed("backend", self.backend.maybe_run, len(self.tracker.graph.keyframes))
        if self.mapper is None or not self.tracker.initialised:
            return
        count = len(self.tracker.graph.keyframes)
        ready = [k for k in range(count) if k not in self.submitted and k + self.lag < count]
        if ready:
            self._submit(ready)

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
                image = torch.from_numpy(np.ascontiguousarray(kf.image.transpose(2, 0, 1)))
                pose, median = kf.pose.copy(), float(np.median(kf.disparity))
            self._timed("mapping", self.mapper.add_keyframe, k, image, torch.from_numpy(fused.depth),
                        pose, self.intrinsics)
            self.mapped[k] = MappedKeyframe(pose, median)
            self._timed("mapping", self.mapper.optimize)
            if self.viz is not None:
                self._timed("viz", self.viz.keyframe, kf.frame, kf.image, fused, fused.mono_depth)
                self._timed("viz", self._log_map, kf.frame, pose)

    def _follow_geometry(self) -> None:
        """Deform the map for every mapped keyframe whose pose or depth scale has changed."""
        poses, ratios = {}, {}
        with self.lock:
            self._collect_changes(poses, ratios)
        if poses or ratios:
            self.mapper.update_keyframes(poses, ratios)

    def _collect_changes(self, poses: dict, ratios: dict) -> None:
        for k, state in list(self.mapped.items()):
            kf = self.tracker.graph.keyframes[k]
            if not np.allclose(kf.pose, state.pose, atol=1e-7):
                poses[k] = kf.pose.copy()
            median = float(np.median(kf.disparity))
            ratio = state.median_disparity / median if median > 0 else 1.0
            if abs(ratio - 1.0) > 1e-6:
                ratios[k] = ratio
            self.mapped[k] = MappedKeyframe(kf.pose.copy(), median)

    def _fuse(self, k: int) -> FusedDepth:
        """Proxy depth of keyframe k from the current geometry (mapping resolution)."""
        kf = self.tracker.graph.keyframes[k]
        frame = self.dataset[kf.frame] if self.prior is not None else None
        fused = proxy_depths(self.tracker.graph, k, self.fusion_cfg, self.stride, self.camera, self.prior,
                             frame)[self.fusion_cfg["mode"]]
        self.fused[k] = fused
        return fused

    def _log_keyframe_state(self, index: int, frame) -> None:
        graph = self.tracker.graph
        centres = graph.poses[:, :3, 3]
        self.viz.frame(index, graph.keyframes[-1].pose, frame.image)
        self.viz.trajectory(index, centres)
        loops = self.backend.loop_pairs if self.backend is not None else ()
        self.viz.graph(index, centres, sorted(graph.edges), loops)
        self.viz.timings(index, self.timings)

    def _log_map(self, frame_index: int, pose: np.ndarray) -> None:
        """The Gaussian centres after a mapping step (called from the thread that owns the mapper)."""
        with torch.no_grad():
            means = self.mapper.model.activated().means.numpy()
            colors = self.mapper.model.colors(torch.from_numpy(pose[:3, 3]).float()).numpy()
        self.viz.map(frame_index, means, colors)

    def _num_gaussians(self) -> int:
        return 0 if self.mapper is None else self.mapper.num_gaussians

    # ----------------------------------------------------------------------------------- ending
    def finish(self, interrupted: bool = False) -> None:
        """Final global BA, remaining keyframes, refinement (skipped when interrupted), outputs."""
        from fgslam.outputs import write_outputs

        if self.frames_done == 0:
            raise RuntimeError("no frame was processed; nothing to write")
        if self.worker is not None:
            self.worker.close()
        if not interrupted:
            if self.backend is not None:
                self._timed("backend", self.backend.finish)
            if self.mapper is not None:
                remaining = [k for k in range(len(self.tracker.graph.keyframes)) if k not in self.submitted]
                if remaining:
                    self.submitted.update(remaining)
                    self._map(remaining)
                self._timed("deformation", self._follow_geometry)
                for k in self.mapped:
                    self._timed("fusion", self._fuse, k)
                self._timed("refinement", self.mapper.finalize)
        result = self._timed("tracking", self.tracker.result)
        if self.viz is not None:
            self._timed("viz", self._log_final, result)
        self._timed("exports", write_outputs, self, result, interrupted)

    def _log_final(self, result) -> None:
        """The whole trajectory (and GT, Sim(3)-aligned onto the estimate) at the last frame."""
        last = self.frames_done - 1
        gt = self.dataset.gt_poses()
        gt_positions = None
        if gt is not None:
            from fgslam.eval.trajectory import align_trajectories
            known = np.isfinite(gt[: self.frames_done]).all(axis=(1, 2))
            if known.sum() >= 3:
                try:
                    aligned = align_trajectories((self.dataset.timestamps[: self.frames_done][known], gt[: self.frames_done][known]),
                                                 (result.timestamps, result.poses))
                    gt_positions = aligned.est_poses[:, :3, 3]
                except ValueError:
                    gt_positions = None
        self.viz.trajectory(last, result.poses[:, :3, 3], gt_positions)
        self.viz.timings(last, self.timings)
        self.viz.close()
