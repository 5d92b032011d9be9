"""The streaming tracker: frames in, keyframe graph + a pose for every frame out.

Per frame: flow from the last keyframe (motion filter). Per new keyframe: place it by motion-only
refinement on that flow, add temporal, proximity and (optionally) parallax edges, then `refine_rounds` times
predict each new edge's flow from the current geometry, let the flow method refine it (init_flow) and re-run the
window optimisation (DESIGN: geometry-initialised flow stands in for DROID's learned update).

Gauge: during warm-up keyframe 0 is held and, once it is optimised, inverse depths are normalised to
median 1 (poses rescaled to match), which fixes the monocular scale; afterwards the `fixed_keyframes`
oldest keyframes of the sliding window are held, so pose, orientation and scale are all pinned by
already-estimated geometry (two held poses fix the scale through their distance).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from factors import init_scale_shift
from fgslam.fusion.consistency import consistency_count, neighbour_indices
from fgslam.geometry import interpolate_pose
from fgslam.graph import Edge, KeyframeGraph, measure_edges
from fgslam.graph.grid import grid_intrinsics
from fgslam.plugins import PluginSet
from fgslam.tracking.motion_filter import FlowMeasurement, MotionFilter
from fgslam.tracking.motion_only import refine_pose
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.smoothing import moment_noise, smooth_poses
from fgslam.tracking.two_view import two_view_motion
from fgslam.tracking.window import WindowOptimizer, WindowSettings

FORWARD_COSINE = 0.9
"""`warmup_init: auto` places a warm-up keyframe by its two-view motion when the direction of travel is within
26 degrees of the optical axis: that is where constant initial depths read the step as a sideways one
(fgslam/tracking/two_view.py says why). Driving and walking run within a few degrees of it; a wider cone
(45 degrees) let the noisy two-view motion of small sideways steps (a 160x120 orbit) take the essential
placement, with more jitter than the flow's. Sideways and rotating steps keep the flow placement."""


def is_forward_step(step: np.ndarray) -> bool:
    """Whether the unit translation of `step` (T_ref_new) runs along the reference camera's optical axis."""
    return abs(float(step[2, 3])) >= FORWARD_COSINE * float(np.linalg.norm(step[:3, 3]))


@dataclass
class TrackingResult:
    timestamps: np.ndarray            # (N,) every input frame
    poses: np.ndarray                 # (N, 4, 4) T_wc of every input frame
    keyframe_indices: np.ndarray      # (K,) input-frame index of each keyframe
    keyframe_poses: np.ndarray        # (K, 4, 4)
    keyframe_disparities: np.ndarray  # (K, h, w) inverse depth at grid resolution
    scale_shift: np.ndarray           # (K, 2) mono prior [theta, gamma]; NaN where a keyframe has none
    rejected: int                     # rejected updates (diverged window stages, untrackable frames)
    graph: KeyframeGraph              # the whole graph (edges with flow targets and weights) for the backend


@dataclass
class _Frame:
    index: int
    timestamp: float
    keyframe: int | None              # keyframe id if this frame is one
    reference: int                    # last keyframe before it (its flow measurement is against it)
    measurement: FlowMeasurement | None


class Tracker:
    """`track(frame)` for each frame in order, then `result()` (callable at any time).

    `intrinsics` (fx, fy, cx, cy) belong to the frames' images; `flow` is a flow estimator
    (`fgslam.flow.make_flow`); `prior` an optional mono-depth prior (`fgslam.priors.make_prior`):
    with it, keyframe depths start from it and DSPO's second stage fits its scale/shift. `plugins`
    (`fgslam.plugins.PluginSet`) add their terms to every window problem and may fix the scale.
    Where the poses come from is in `_initial_pose`, `_place`, `_stages`, `_normalise_scale`,
    `_depth_anchor` and `_frame_poses`: `PosedTracker` (fgslam/tracking/posed.py) overrides them to hold
    given poses.
    """

    def __init__(self, intrinsics, settings: TrackerSettings, flow, prior=None, plugins: PluginSet | None = None):
        self.s, self.flow, self.prior = settings, flow, prior
        self.plugins = plugins if plugins is not None else PluginSet()
        self.graph = KeyframeGraph(grid_intrinsics(intrinsics, settings.stride))
        self.motion = MotionFilter(flow, settings.stride, settings.motion_threshold, settings.min_confidence,
                                   settings.flow_border)
        self.window_optimizer = WindowOptimizer(WindowSettings(
            settings.alpha1, settings.alpha2, settings.robust,
            settings.min_valid_fraction, settings.max_cost_ratio), self.plugins)
        self.frames: list[_Frame] = []
        self.rejected = 0
        self.initialised = False
        self._previous = None         # (frame, image, measurement) of the last trackable non-keyframe

    # ------------------------------------------------------------------------------------ streaming

    def track(self, frame) -> None:
        image = np.asarray(frame.image, dtype=np.float32)
        if not self.graph.keyframes:
            self._first_keyframe(frame, image)
            return
        reference = self.graph.keyframes[-1]
        m = self.motion.measure(reference.image, image)
        if m.confidence < self.s.min_confidence and self._promote_previous():
            reference = self.graph.keyframes[-1]
            m = self.motion.measure(reference.image, image)
        self._previous = None
        if self.motion.is_keyframe(m):
            self._new_keyframe(frame, image, m)
            return
        if m.confidence < self.s.min_confidence:
            self.rejected += 1        # untrackable frame (black, blurred): it gets an interpolated pose
            m = None
        elif self.s.keyframe_before_loss:
            self._previous = (frame, image, m)
        self.frames.append(_Frame(frame.index, float(frame.timestamp), None, reference.id, m))

    def _promote_previous(self) -> bool:
        """With `keyframe_before_loss`: the previous frame, trackable from the last keyframe, becomes a
        keyframe when this one is not. Motion that stays under the threshold per frame but outruns the flow
        within a few frames (a camera driving forward: the flow at the image border grows fastest) would
        otherwise never make another keyframe, every later frame being as untrackable."""
        if self._previous is None:
            return False
        frame, image, m = self._previous
        self.frames.pop()             # its non-keyframe record; _new_keyframe writes the keyframe's
        self._new_keyframe(frame, image, m)
        return True

    def _first_keyframe(self, frame, image) -> None:
        mono = self._mono(frame, image)
        disparity = np.ones(self._grid_shape(image)) if mono is None else 1.0 / mono
        kf = self.graph.add_keyframe(frame=frame.index, timestamp=float(frame.timestamp), image=image,
                                     pose=self._initial_pose(frame), disparity=disparity / disparity.mean(),
                                     mono=mono)
        self.frames.append(_Frame(frame.index, float(frame.timestamp), kf.id, kf.id, None))

    def _new_keyframe(self, frame, image, m: FlowMeasurement) -> None:
        ref = self.graph.keyframes[-1]
        kf = self.graph.add_keyframe(frame=frame.index, timestamp=float(frame.timestamp), image=image,
                                     pose=self._place(frame, m),
                                     disparity=ref.disparity.copy(),  # its neighbour's depths: a close start
                                     mono=self._mono(frame, image))
        self.frames.append(_Frame(frame.index, float(frame.timestamp), kf.id, ref.id, None))
        self.graph.set_edge(Edge(ref.id, kf.id, m.targets, m.weight))
        n = len(self.graph.keyframes)
        if n < self.s.warmup:
            self._flow_edges([p for p in self.graph.temporal_pairs(kf.id, self.s.radius) if p not in self.graph.edges])
            return
        if not self.initialised:
            self._initialise()
            return
        pairs = self.graph.temporal_pairs(kf.id, self.s.radius)
        proximity = self.graph.proximity_pairs(kf.id, self.s.radius, self.s.proximity_max_flow,
                                               self.s.proximity_nms, self.s.max_proximity_edges)
        pairs += proximity
        if self.s.parallax_edges:
            pairs += self.graph.parallax_pairs(kf.id, self.s.radius, self.s.proximity_max_flow, self.s.proximity_nms,
                                               self.s.parallax_edges,
                                               exclude=tuple(k for k, j in proximity if j == kf.id))
        window = list(range(max(0, n - self.s.window), n))
        self._refine(pairs, window, set(window[:self.s.fixed_keyframes]), self.s.refine_rounds, self.s.iterations)

    def _initial_pose(self, frame) -> np.ndarray:
        """Keyframe 0 defines the world frame."""
        return np.eye(4)

    def _place(self, frame, m: FlowMeasurement) -> np.ndarray:
        """A new keyframe's starting pose: motion-only refinement on its flow from the last keyframe
        (during warm-up with `warmup_init: essential`, the two-view motion instead; with `auto`, the two-view
        motion where it says the camera moved forward: `is_forward_step`)."""
        ref = self.graph.keyframes[-1]
        if not self.initialised and self.s.warmup_init != "flow":
            two_view = two_view_motion(m.targets, m.weight, self.graph.intrinsics)
            if two_view is not None and (self.s.warmup_init == "essential" or is_forward_step(two_view.pose)):
                return ref.pose @ self._scaled_step(two_view.pose, two_view.median_disparity / np.median(ref.disparity))
        placed = refine_pose(ref.pose, ref.disparity, m.targets, m.weight, self.graph.intrinsics, ref.pose)
        return placed.pose if placed.converged else ref.pose

    @staticmethod
    def _scaled_step(step: np.ndarray, length: float) -> np.ndarray:
        """`step` (unit translation) with its translation of `length`: the step whose triangulated
        inverse depths have the reference keyframe's median."""
        step = step.copy()
        step[:3, 3] *= length
        return step

    def _initialise(self) -> None:
        """Warm-up: optimise every keyframe so far with keyframe 0 held, then fix the scale."""
        n = len(self.graph.keyframes)
        pairs = sorted({p for k in range(n) for p in self.graph.temporal_pairs(k, self.s.radius)})
        self._refine(pairs, list(range(n)), {0}, self.s.warmup_rounds, self.s.warmup_iterations)
        self._normalise_scale()
        self.initialised = True

    def _normalise_scale(self) -> None:
        """Fix the monocular scale: median inverse depth 1 (KeyframeGraph.normalise_scale), or the frame and
        units of a plug-in that can tell them (PluginSet.fix_gauge)."""
        self.plugins.fix_gauge(self.graph)

    # --------------------------------------------------------------------------- flow + optimisation

    def _refine(self, pairs, window: list[int], fixed: set[int], rounds: int, iterations: int) -> None:
        """Geometry-initialised flow on `pairs`, then the window optimisation; `rounds` times."""
        for _ in range(rounds):
            self._flow_edges(pairs)
            for stage in self._stages():
                low_error = None
                if stage in ("scales", "joint"):
                    self._init_scale_shift(window)
                    low_error = self._low_error(window)
                report = self.window_optimizer.optimize(self.graph, window, fixed, stage, iterations, low_error,
                                                        self._depth_anchor(), self._depth_damping())
                if not report.accepted and report.reason != "no edges":
                    self.rejected += 1

    def _depth_anchor(self) -> float:
        """Weight holding the held keyframes' depths (none during warm-up: no depth is estimated yet)."""
        return self.s.depth_anchor if self.initialised else 0.0

    def _depth_damping(self) -> float:
        """Weight holding the free keyframes' depths near their last estimate (none during warm-up: no
        estimate yet, every depth starts at 1)."""
        return self.s.depth_damping if self.initialised else 0.0

    def _stages(self) -> list[str]:
        has_prior = self.prior is not None
        if self.s.mode == "dba" or not has_prior:
            return ["poses"]
        if self.s.mode == "joint":
            return ["joint"]
        return ["poses", "scales"] * self.s.dspo_rounds

    def _flow_edges(self, pairs) -> None:
        """(Re-)estimate the flow of edges (i, j), seeded with the flow the current geometry predicts."""
        for edge in measure_edges(self.graph, self.flow, pairs, self.s.flow_border):
            self.graph.set_edge(edge)

    def _init_scale_shift(self, window) -> None:
        for i in window:
            kf = self.graph.keyframes[i]
            if kf.mono is not None and kf.scale_shift is None:
                valid = np.isfinite(kf.mono) & (kf.mono > 0)
                fit = init_scale_shift(kf.disparity, kf.mono, valid)
                self.graph.write(i, scale_shift=np.asarray(fit, dtype=np.float64))

    def _low_error(self, window) -> dict[int, np.ndarray]:
        """Multi-view consistent pixels (n_i >= consistency_min) of each window keyframe."""
        kfs = self.graph.keyframes
        masks = {}
        for i in window:
            neighbours = neighbour_indices(i, len(kfs), self.s.consistency_neighbours)
            if not neighbours:
                masks[i] = np.zeros(kfs[i].disparity.shape, dtype=bool)
                continue
            count, _ = consistency_count(
                torch.from_numpy(kfs[i].pose), torch.from_numpy(1.0 / kfs[i].disparity),
                torch.from_numpy(np.stack([kfs[k].pose for k in neighbours])),
                torch.from_numpy(np.stack([1.0 / kfs[k].disparity for k in neighbours])),
                self.graph.intrinsics, self.s.consistency_eta)
            masks[i] = count.numpy() >= self.s.consistency_min
        return masks

    # ------------------------------------------------------------------------------------- helpers

    def _grid_shape(self, image) -> tuple[int, int]:
        return image.shape[0] // self.s.stride, image.shape[1] // self.s.stride

    def _mono(self, frame, image) -> np.ndarray | None:
        """The prior's depth pooled to the grid (None without a prior)."""
        if self.prior is None:
            return None
        depth = np.asarray(self.prior(image, frame).depth(), dtype=np.float32)
        h, w = self._grid_shape(image)
        return cv2.resize(depth, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)

    # ------------------------------------------------------------------------------------- results

    def result(self) -> TrackingResult:
        if not self.frames:
            raise RuntimeError("Tracker.result(): no frame was tracked")
        kfs = self.graph.keyframes
        poses = self._frame_poses()
        scale_shift = np.array([kf.scale_shift if kf.scale_shift is not None else [np.nan, np.nan] for kf in kfs],
                               dtype=np.float64).reshape(-1, 2)
        return TrackingResult(
            timestamps=np.array([f.timestamp for f in self.frames]), poses=poses,
            keyframe_indices=np.array([kf.frame for kf in kfs], dtype=np.int64),
            keyframe_poses=self.graph.poses, keyframe_disparities=self.graph.disparities,
            scale_shift=scale_shift, rejected=self.rejected, graph=self.graph)

    def latest_pose(self) -> np.ndarray:
        """The pose of the frame tracked last, as it is known now: a keyframe's own, a non-keyframe's refined on
        its flow from its reference keyframe (`result()` later re-solves it between the keyframes around it)."""
        if not self.frames:
            raise RuntimeError("Tracker.latest_pose(): no frame was tracked")
        return self._measured_pose(self.frames[-1])[0]

    def _frame_poses(self) -> np.ndarray:
        """Every frame's pose: keyframes as the graph has them, non-keyframes refined on their own flow
        (`refine`); with `smooth`, all of them then solved together under a constant-velocity prior
        (smoothing.py)."""
        measured = [self._measured_pose(f) for f in self.frames]
        poses = np.stack([pose for pose, _ in measured])
        if self.s.nonkeyframes != "smooth" or len(poses) < 3:     # two poses have no second difference
            return poses
        timestamps = np.array([f.timestamp for f in self.frames])
        return smooth_poses(timestamps, poses, np.array([ok for _, ok in measured]), moment_noise(timestamps, poses))

    def _measured_pose(self, f: _Frame) -> tuple[np.ndarray, bool]:
        """(pose, whether it is measured): a keyframe's own pose; a non-keyframe's refined on its flow from its
        reference keyframe, started between the keyframes around it (that guess alone, unmeasured, with
        `interpolate` or when the frame has no usable flow)."""
        kfs = self.graph.keyframes
        if f.keyframe is not None:
            return kfs[f.keyframe].pose.copy(), True
        ref = kfs[f.reference]
        after = kfs[f.reference + 1] if f.reference + 1 < len(kfs) else None
        if after is None:
            guess = ref.pose
        else:
            alpha = (f.timestamp - ref.timestamp) / max(after.timestamp - ref.timestamp, 1e-9)
            guess = interpolate_pose(ref.pose, after.pose, float(np.clip(alpha, 0.0, 1.0)))
        if self.s.nonkeyframes == "interpolate" or f.measurement is None:
            return guess, False
        refined = refine_pose(ref.pose, ref.disparity, f.measurement.targets, f.measurement.weight,
                              self.graph.intrinsics, guess)
        return (refined.pose, True) if refined.converged else (guess, False)
