"""Tracking frontend: motion filter, DSPO sliding window over the keyframe graph (fgslam/graph), a pose for
every frame."""
from fgslam.tracking.posed import PosedTracker
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker, TrackingResult

__all__ = ["PosedTracker", "Tracker", "TrackerSettings", "TrackingResult"]
