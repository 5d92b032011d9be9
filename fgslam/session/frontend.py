"""The tracking frontend of a run: the tracker with its flow method, mono prior and graph plug-ins.

The tracker estimates the poses (`Tracker`), or holds the ones `tracking.source` gives (`PosedTracker`,
fgslam/data/pose_source.py; no backend runs then: loop closure and global BA would move them). `track(frame)`
tracks one frame and says which keyframes it added; a frame whose image is one value everywhere is
tracked too, and counted (`uninformative`).
"""
from __future__ import annotations

import copy

import numpy as np
from threadpoolctl import threadpool_limits

from fgslam.console import LOG
from fgslam.data.pose_source import given_poses
from fgslam.settings import settings_from
from fgslam.tracking.posed import PosedTracker
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker


def frontend_only(cfg: dict) -> dict:
    """A copy of `cfg` with the backend and the map switched off: the tracking frontend alone, through
    the session's loop (benchmarks compare it with the full SLAM trajectory)."""
    cfg = copy.deepcopy(cfg)
    cfg["backend"].update(loop=False, global_ba=False)
    cfg["mapping"]["enabled"] = False
    return cfg


class Frontend:
    """`flow` and `prior` replace the ones the config names; `plugins` (`graph.plugins` names or factories,
    fgslam/plugins) come after the config's `graph.plugins`; the prior caches in `run_dir` when there is one.
    `settings`: the `tracking:` section as the tracker reads it (TrackerSettings)."""

    def __init__(self, cfg: dict, dataset, run_dir, flow=None, prior=None, plugins=()):
        from fgslam.flow import make_flow_from_config
        from fgslam.plugins import RunView, load_plugins
        from fgslam.priors import prior_from_config

        self.settings = settings = settings_from(cfg["tracking"], TrackerSettings, "tracking")
        self.given_poses = given_poses(settings, dataset)     # None: SLAM estimates the poses
        self.prior = prior if prior is not None else prior_from_config(cfg, run_dir)
        self.flow = flow if flow is not None else make_flow_from_config(settings, device=cfg["device"])
        self.plugins = load_plugins([*cfg["graph"]["plugins"], *plugins], RunView(cfg, dataset, settings.stride))
        if self.plugins:
            LOG.info("graph plug-ins: %s", ", ".join(self.plugins.labels))
        intrinsics = tuple(float(v) for v in dataset.camera.intrinsics)
        if self.given_poses is None:
            self.tracker = Tracker(intrinsics, settings, self.flow, prior=self.prior, plugins=self.plugins)
        else:
            self.tracker = PosedTracker(intrinsics, settings, self.flow, self.given_poses, prior=self.prior,
                                        plugins=self.plugins)
        self.frames_done = 0                        # frames tracked
        self.uninformative: list[int] = []          # frames whose image is a single value

    @property
    def graph(self):
        return self.tracker.graph

    def track(self, frame, lock, timer) -> range:
        """Track `frame` holding `lock` (the graph's readers take it), its time in `timer`'s `tracking`; the ids
        of the keyframes it added (it, or also the frame before it: `tracking.keyframe_before_loss`)."""
        if not np.ptp(frame.image):
            self.uninformative.append(frame.index)
            LOG.warning("frame %d (timestamp %.6f) is one value everywhere (a black or dropped frame): it carries no "
                        "information, and it is counted in metrics.json (uninformative_frames)", frame.index,
                        frame.timestamp)
        before = len(self.graph.keyframes)
        # Tracking's linear algebra is many tiny problems: one BLAS thread is faster (run.py).
        with lock, threadpool_limits(limits=1, user_api="blas"):
            timer.timed("tracking", self.tracker.track, frame)
        self.frames_done += 1
        return range(before, len(self.graph.keyframes))
