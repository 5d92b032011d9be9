"""The sequential loop the pipeline runs: track each frame, run the backend after each new keyframe."""
from __future__ import annotations

from fgslam.backend.backend import Backend
from fgslam.backend.settings import BackendSettings
from fgslam.backend.update import BackendUpdate
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker, TrackingResult


def track_with_backend(dataset, cfg: dict, flow, prior=None, on_update=None
                       ) -> tuple[TrackingResult, Backend, list[BackendUpdate]]:
    """Track `dataset` with the `tracking:` settings of `cfg` and the backend of `cfg['backend']`.

    `on_update(update)` is called with every BackendUpdate as it happens (the mapper deforms there);
    the final global BA's update is the last element of the returned list.
    """
    c = dataset.camera
    tracker = Tracker((c.fx, c.fy, c.cx, c.cy), TrackerSettings.from_config(cfg["tracking"]), flow, prior=prior)
    backend = Backend(tracker.graph, flow, BackendSettings.from_config(cfg["backend"]))
    updates: list[BackendUpdate] = []

    def emit(update):
        if update is not None:
            updates.append(update)
            if on_update is not None:
                on_update(update)

    for index in range(len(dataset)):
        count = len(tracker.graph.keyframes)
        tracker.track(dataset[index])
        if len(tracker.graph.keyframes) > count and tracker.initialised:
            emit(backend.maybe_run(len(tracker.graph.keyframes)))
    emit(backend.finish())
    return tracker.result(), backend, updates
