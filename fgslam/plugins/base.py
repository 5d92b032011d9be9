"""What a graph plug-in is and what it sees of the run.

A plug-in adds terms to every problem the run solves: the frontend window (LM), the streaming and final
global BAs (LM) and the loop updates (iSAM2). Two kinds of terms, because depths are not GTSAM
variables (they live inside each keyframe's `DenseFlowFactor`, eliminated by variable projection):

- `pose_factors(run, keyframes)`: ordinary GTSAM factors on the pose keys of `keyframes`, the keyframes
  whose poses are variables of the problem being built (`run.keyframe(i).pose_key`);
- `depth_terms(run, keyframe)`: per-pixel inverse-depth terms (`factors.DepthTerms`) of one keyframe,
  folded into that keyframe's depth solve and elimination wherever its factor appears.

A plug-in that fixes gauge directions (metric scale, a world frame) says so in `fixes()` and gives the
similarity that takes the run's world into its own frame and units in `world(run)`: where the run would
normalise the scale (end of the warm-up, each global BA) it applies that instead, and the global BA drops
the gauge priors the plug-in replaces (problem.gauge_factors).
"""
from __future__ import annotations

import copy
from collections.abc import Iterable
from dataclasses import dataclass
from types import MappingProxyType

import gtsam
import numpy as np

from factors import DepthTerms
from fgslam.geometry import Sim3
from fgslam.graph.keys import pose_key

GAUGE_DIRECTIONS = frozenset({"scale", "position"})


def _read_only(array: np.ndarray | None) -> np.ndarray | None:
    if array is None:
        return None
    view = np.asarray(array).view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True)
class KeyframeView:
    """One keyframe as it is now: `pose` T_wc (4x4), `disparity` inverse depths on the tracker grid,
    `scale_shift` the mono prior's [theta, gamma] (None without one). The arrays are read-only."""

    id: int
    frame: int                  # index of the dataset frame
    timestamp: float
    pose_key: int               # GTSAM key of its pose
    pose: np.ndarray
    disparity: np.ndarray
    scale_shift: np.ndarray | None


class RunView:
    """A read-only view of the run for plug-ins: the dataset (`dataset[i]` loads frame i, with its GT
    depth where the dataset has it), `timestamps` of every frame, the `camera` of the frames' images, the
    tracker grid (`stride`, `grid_intrinsics`), the resolved `config`, and the keyframes as they are now."""

    def __init__(self, config: dict, dataset, stride: int, graph=None):
        self.config = MappingProxyType(copy.deepcopy(config))
        self.dataset = dataset
        self.timestamps = _read_only(np.asarray(dataset.timestamps, dtype=np.float64))
        self.camera = dataset.camera
        self.stride = int(stride)
        self._graph = graph

    def at(self, graph) -> RunView:
        """The same view over `graph`'s keyframes."""
        view = RunView.__new__(RunView)
        view.__dict__.update(self.__dict__)
        view._graph = graph
        return view

    @property
    def grid_intrinsics(self) -> tuple[float, float, float, float] | None:
        """(fx, fy, cx, cy) of the tracker grid the inverse depths live on (None before the first keyframe)."""
        return None if self._graph is None else self._graph.intrinsics

    @property
    def num_keyframes(self) -> int:
        return 0 if self._graph is None else len(self._graph.keyframes)

    def keyframe(self, i: int) -> KeyframeView:
        kf = self._graph.keyframes[i]
        return KeyframeView(kf.id, kf.frame, kf.timestamp, pose_key(kf.id), _read_only(kf.pose),
                            _read_only(kf.disparity), _read_only(kf.scale_shift))

    def keyframes(self) -> list[KeyframeView]:
        return [self.keyframe(i) for i in range(self.num_keyframes)]


class GraphPlugin:
    """Base class of graph plug-ins: override what the plug-in contributes (module docstring).

    A factory (`package.module:factory` in `graph.plugins`, or a callable passed to `fgslam.run`) is
    called once, at set-up, with the `RunView` (no keyframes yet) and returns a `GraphPlugin`. A factory that
    declares `Settings` (a frozen dataclass of its keys) is called with them too, read from `graph.<name>`
    (fgslam/plugins/loading.py).
    """

    def pose_factors(self, run: RunView, keyframes: list[int]) -> Iterable[gtsam.NonlinearFactor]:
        """GTSAM factors on the pose keys of `keyframes` (only those: the others are not variables here)."""
        return ()

    def depth_terms(self, run: RunView, keyframe: int) -> DepthTerms | None:
        """Inverse-depth terms on keyframe `keyframe`'s grid, or None."""
        return None

    def fixes(self) -> frozenset[str]:
        """Gauge directions ("scale", "position") the plug-in's terms hold now."""
        return frozenset()

    def world(self, run: RunView) -> Sim3 | None:
        """The similarity taking the run's world into the plug-in's frame and units, None while it cannot
        tell (the run then normalises the scale itself). The run applies what this returns to every
        keyframe before it asks for the plug-in's terms again."""
        return None
