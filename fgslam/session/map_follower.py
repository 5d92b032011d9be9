"""The Gaussian map, following the keyframe graph.

A keyframe is mapped (its proxy depth fused, then `Mapper.add_keyframe` and `optimize`) once the keyframes its
fusion neighbours need (the largest positive offset in `fusion.neighbours`) exist, or at the end; with
`pipeline.mode: async` on the mapping thread (fgslam/session/mapping_worker.py) while tracking goes on. Before each
mapping step the map follows the graph (`follow`): the graph counts every change of a keyframe's geometry in
its revision, so only the mapped keyframes whose revision has changed since the last look are compared with
what the map was built from. Their Gaussians are deformed (`Mapper.update_keyframes`), and the views the change
bent are re-fitted (`Mapper.refit` says why deformation alone cannot keep them).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from fgslam.backend.settings import BackendSettings
from fgslam.console import stage
from fgslam.fusion.fuse import FusedDepth, FusionSettings, proxy_depths
from fgslam.geometry import rotation_angle_deg
from fgslam.runtime.heap import release_freed
from fgslam.runtime.stop import STOP
from fgslam.session.mapping_worker import MappingWorker
from fgslam.settings import settings_from
from fgslam.settings.sections import PipelineSettings
from fgslam.tracking.settings import TrackerSettings
from mapping.config import MapperConfig

if TYPE_CHECKING:
    from fgslam.backend import BackendUpdate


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
class MappedKeyframe:
    """What the map was built from for one keyframe, and the graph's revision of the keyframe then."""

    pose: np.ndarray
    median_disparity: float
    revision: int


@dataclass
class KeptProxy:
    """What the outputs read of a keyframe's fusion, kept for every keyframe until the run is written: the
    proxy depth and the multi-view weight, both float16 (the precision `proxy_depth/*.npy` is written in).
    The rest of a `FusedDepth` (the count and both input depths, full resolution) is not kept: it was the
    largest per-keyframe memory of a run."""

    depth: np.ndarray
    w_mv: np.ndarray


def make_mapper(cfg: dict):
    """The run's `Mapper` (`mapping`; the gsplat rasterizer on a CUDA device); None without `mapping.enabled`."""
    mapping = settings_from(cfg["mapping"], MapperConfig, "mapping")
    if not mapping.enabled:
        return None
    from mapping.mapper import Mapper
    if cfg["device"] == "cuda" and mapping.backend == "cpu":
        mapping = dataclasses.replace(mapping, backend="gsplat")
    return Mapper(mapping, seed=cfg["seed"])


class MapFollower:
    """`mapper` following `graph` (module docstring). `cfg`: the run's config (`fusion`, `tracking.stride`,
    `backend.refit_*`, `pipeline.mode`); `dataset`: the frames (their camera, the prior's images); `prior`: the
    mono prior or None; `lock`: the lock the graph's writers hold; `timer`: the run's `StageTimes`;
    `recorder`: the run's rerun recording (fgslam/viz/recorder.py) or None."""

    def __init__(self, mapper, graph, cfg: dict, dataset, prior, lock, timer, recorder=None):
        self.mapper, self.graph, self.dataset, self.prior = mapper, graph, dataset, prior
        self.lock, self.timer, self.recorder = lock, timer, recorder
        self.fusion = settings_from(cfg["fusion"], FusionSettings, "fusion")
        self.refit = settings_from(cfg["backend"], BackendSettings, "backend")
        self.stride = settings_from(cfg["tracking"], TrackerSettings, "tracking").stride
        self.intrinsics = tuple(float(v) for v in dataset.camera.intrinsics)
        self.lag = max([0] + [o for o in self.fusion.neighbours if o > 0])
        self.mapped: dict[int, MappedKeyframe] = {}
        self.fused: dict[int, KeptProxy] = {}
        self.submitted: set[int] = set()
        self._remaining: list[int] = []
        mode = settings_from(cfg["pipeline"], PipelineSettings, "pipeline").mode
        self.worker = MappingWorker(self._map) if mode == "async" else None

    # ------------------------------------------------------------------------------ streaming
    def keyframes_added(self, count: int) -> None:
        """Map the keyframes among the graph's first `count` that are due (their fusion neighbours exist)."""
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
        """Follow the graph, then add and optimise each new keyframe (either thread)."""
        self.follow()
        for k in kf_ids:
            with self.lock:
                fused = self.timer.timed("fusion", self._fuse, k)
                kf = self.graph.keyframes[k]
                image = torch.from_numpy(kf.pixels).permute(2, 0, 1)    # shares the tracker's 8-bit keyframe image
                state = self._state(k)
            self.timer.timed("mapping", self.mapper.add_keyframe, k, image, torch.from_numpy(fused.depth),
                             state.pose, self.intrinsics)
            self.mapped[k] = state
            self.timer.timed("mapping", self.mapper.optimize, None, STOP.check)
            release_freed()              # its renders and gradients
            if self.recorder is not None:
                self.timer.timed("viz", self.recorder.keyframe_mapped, kf, fused, self.mapper, state.pose)

    def _state(self, k: int) -> MappedKeyframe:
        kf = self.graph.keyframes[k]
        return MappedKeyframe(kf.pose.copy(), float(np.median(kf.disparity)), kf.revision)

    def _fuse(self, k: int) -> FusedDepth:
        """Proxy depth of keyframe k from the current geometry (mapping resolution)."""
        kf = self.graph.keyframes[k]
        frame = self.dataset[kf.frame] if self.prior is not None else None
        fused = proxy_depths(self.graph, k, self.fusion, self.stride, self.dataset.camera, self.prior,
                             frame)[self.fusion.mode]
        self.fused[k] = KeptProxy(fused.depth.astype(np.float16), fused.w_mv.astype(np.float16))
        return fused

    # -------------------------------------------------------------------------- following
    def follow(self) -> list[int]:
        """Deform the map for every mapped keyframe whose pose or depth scale has changed, then re-fit the
        views the change bent; returns the keyframes re-fitted (stage time `deformation`, the re-fit's also
        `refit`)."""
        return self.timer.timed("deformation", self._follow)

    def _follow(self) -> list[int]:
        with self.lock:
            poses, ratios, bent = self.changes()
        if poses or ratios:
            self.mapper.update_keyframes(poses, ratios)
        steps = self.refit.refit_steps
        if not (bent and steps):
            return []
        self.timer.timed("refit", self.mapper.refit, bent, steps, STOP.check)
        return bent

    def changes(self) -> tuple[dict[int, np.ndarray], dict[int, float], list[int]]:
        """Each mapped keyframe's change since the last look (under the graph's lock), as `(poses, ratios, bent)`:
        the new poses and depth ratios (old / new median inverse depth) `Mapper.update_keyframes` takes, and
        the keyframes the change bent: rotated by more than `backend.refit_rotation_deg`, or whose centre or
        depth moved by more than `backend.refit_shift` of its median depth beyond the common rescaling (a
        global BA renormalises the world scale about the origin, which deformation follows exactly; a
        keyframe's own depth change moves its Gaussians along its rays, away from where others see them)."""
        previous = dict(self.mapped)
        poses, ratios = {}, {}
        for k in self.graph.changed({k: state.revision for k, state in previous.items()}):
            old, new = previous[k], self._state(k)
            if not np.allclose(new.pose, old.pose, atol=1e-7):
                poses[k] = self.graph.keyframes[k].pose.copy()
            ratio = old.median_disparity / new.median_disparity if new.median_disparity > 0 else 1.0
            if abs(ratio - 1.0) > 1e-6:
                ratios[k] = ratio
            self.mapped[k] = new
        if not (poses or ratios):
            return poses, ratios, []
        scale = float(np.median([ratios.get(k, 1.0) for k in previous]))
        bent = []
        for k in sorted(set(poses) | set(ratios)):
            old, new = previous[k], self.mapped[k]
            angle = float(rotation_angle_deg(new.pose[:3, :3] @ old.pose[:3, :3].T))
            shift = float(np.linalg.norm(new.pose[:3, 3] - scale * old.pose[:3, 3])) * new.median_disparity
            depth = abs(ratios.get(k, 1.0) / scale - 1.0)
            if angle > self.refit.refit_rotation_deg or max(shift, depth) > self.refit.refit_shift:
                bent.append(k)
        return poses, ratios, bent

    # ------------------------------------------------------------------------------- ending
    def queue_remaining(self) -> None:
        """Before the final BA: on the mapping thread, the keyframes not mapped yet are mapped while it runs
        (and deformed after it); otherwise `finish` maps them."""
        self._remaining = [k for k in range(len(self.graph.keyframes)) if k not in self.submitted]
        if self.worker is not None:
            for k in self._remaining:
                self._submit([k])

    def finish(self, progress: bool) -> None:
        """After the final BA: the keyframes left mapped, the map deformed to the final geometry, every mapped
        keyframe's proxy depth fused from it (the ones the outputs keep), the final refinement."""
        fused = []
        if self.worker is not None:
            # The final geometry's proxy depths read the graph only: they are fused while the queue drains.
            fused = self._fuse_final(sorted(self.submitted), progress)
            with stage("mapping the last keyframes", progress, self.worker.pending, "job") as s:
                self.worker.close(on_done=s.step)
        elif self._remaining:
            self.submitted.update(self._remaining)
            with stage("mapping the last keyframes", progress, len(self._remaining), "kf") as s:
                for k in s.each(self._remaining):
                    self._map([k])
        with stage("deformation", progress) as s:
            refitted = self.follow()
            s.note(f"{len(refitted)} keyframes re-fitted")
        done = set(fused)
        self._fuse_final([k for k in self.mapped if k not in done], progress)
        with stage("refinement", progress, self.mapper.config.final_iters) as s:
            loss = self.timer.timed("refinement", self.mapper.finalize, None, s.step)
            s.note(f"loss {loss:.4f}, {self.mapper.num_gaussians} Gaussians")

    def _fuse_final(self, kf_ids: list[int], progress: bool) -> list[int]:
        """Proxy depths of `kf_ids` from the final geometry; returns `kf_ids`."""
        if kf_ids:
            with stage("fusion", progress, len(kf_ids), "kf") as s:
                for k in s.each(kf_ids):
                    with self.lock:
                        self.timer.timed("fusion", self._fuse, k)
        return kf_ids

    def stop(self) -> None:
        """End the mapping thread after its current step (a stop request) or job (a failure elsewhere)."""
        if self.worker is not None:
            self.worker.close(cancel=True)
