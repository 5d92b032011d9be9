"""The tracker for runs from known poses (`tracking.source` gt | file).

Keyframes still come from the flow motion filter and their inverse depths still come from
geometry-initialised flow, but every pose stays the given one: the window solves depths with the
poses held ("depths" stage), and with a mono prior DSPO's second stage fits its scale/shift as usual.
The warm-up's scale normalisation is skipped, so depths come out in the given poses' units (metres
for GT), and every frame, keyframe or not, reports its given pose.
"""
from __future__ import annotations

import numpy as np

from fgslam.tracking.tracker import Tracker


class PosedTracker(Tracker):
    """`Tracker` whose poses are `poses[frame.index]` (`(N, 4, 4)` T_wc, one per dataset frame)."""

    def __init__(self, intrinsics, settings, flow, poses: np.ndarray, prior=None, plugins=None):
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
            raise ValueError(f"PosedTracker: poses must be finite (N, 4, 4) T_wc, got shape {poses.shape}")
        super().__init__(intrinsics, settings, flow, prior=prior, plugins=plugins)
        self.poses = poses

    def _given(self, index: int) -> np.ndarray:
        if not 0 <= index < len(self.poses):
            raise IndexError(f"PosedTracker: frame {index} has no given pose ({len(self.poses)} poses)")
        return self.poses[index].copy()

    def _initial_pose(self, frame) -> np.ndarray:
        return self._given(frame.index)

    def _place(self, frame, m) -> np.ndarray:
        return self._given(frame.index)

    def _stages(self) -> list[str]:
        """DSPO's stage 1 with the poses held is a depth solve; stage 2 (scale/shift) is unchanged."""
        if self.s.mode == "dba" or self.prior is None:
            return ["depths"]
        return ["depths", "scales"] * self.s.dspo_rounds

    def _depth_anchor(self) -> float:
        """A weak prior at each keyframe's current depths (`tracking.posed_depth_prior`): with the poses
        held, nothing else stops a pixel whose parallax is below the flow noise from running off to
        infinite depth, and the next keyframe starts from its neighbour's depths (TUM fr1/rpy with GT
        poses: whole keyframes collapsed to the minimum-disparity clip without it)."""
        return self.s.posed_depth_prior

    def _normalise_scale(self) -> None:
        """Nothing to normalise: the given poses fix the scale (and rescaling them would break them)."""

    def latest_pose(self) -> np.ndarray:
        return self._given(self.frames[-1].index)

    def _frame_poses(self) -> np.ndarray:
        return np.stack([self._given(f.index) for f in self.frames])
