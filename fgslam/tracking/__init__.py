"""Tracking frontend: motion filter, keyframe graph, DSPO sliding window, a pose for every frame."""
from fgslam.tracking.graph import Edge, Keyframe, KeyframeGraph
from fgslam.tracking.posed import PosedTracker
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker, TrackingResult

__all__ = ["Edge", "Keyframe", "KeyframeGraph", "PosedTracker", "Tracker", "TrackerSettings", "TrackingResult"]
