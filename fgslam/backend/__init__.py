"""Backend: geometric loop closure and global bundle adjustment (GTSAM LM and iSAM2) over the whole
keyframe graph, emitting per-keyframe pose/depth updates for the mapper and the fusion."""
from fgslam.backend.backend import Backend, BackendCounters
from fgslam.backend.run import track_with_backend
from fgslam.backend.settings import BackendSettings
from fgslam.backend.update import BackendUpdate

__all__ = ["Backend", "BackendCounters", "BackendSettings", "BackendUpdate", "track_with_backend"]
