"""`run_tracking`: a dataset through the Tracker with a progress bar (frames/s)."""
from __future__ import annotations

from threadpoolctl import threadpool_limits
from tqdm import tqdm

from fgslam.flow import make_flow_from_config

from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker, TrackingResult


def run_tracking(dataset, cfg_tracking: dict, progress: bool = True, device: str = "cpu", prior=None,
                 frames=None) -> TrackingResult:
    """Track every frame of `dataset` (or the frames `frames` yields instead, e.g. with injected
    failures) using the flow backend of `cfg_tracking` (flow, weights, flow_*); `prior` is an optional mono prior."""
    settings = TrackerSettings.from_config(cfg_tracking)
    flow = make_flow_from_config(cfg_tracking, device=device)
    c = dataset.camera
    tracker = Tracker((c.fx, c.fy, c.cx, c.cy), settings, flow, prior=prior)
    source = frames if frames is not None else (dataset[i] for i in range(len(dataset)))
    # The tracker's linear algebra is many tiny (<= 60x60) problems: a multi-threaded BLAS spends more
    # on waking threads than on the work (a 42x42 eigh: 0.4 ms on one thread, ~20 ms on two, loaded).
    with threadpool_limits(limits=1, user_api="blas"):
        for frame in tqdm(source, total=len(dataset), unit="frame", disable=not progress, desc="tracking"):
            tracker.track(frame)
        return tracker.result()
