"""Backend: geometric loop closure and bundle adjustment (GTSAM LM and iSAM2) over the keyframe graph,
local while streaming and global at the end, its results written into the graph (fgslam/graph). The
streaming loop that calls it is `fgslam.session`."""
from fgslam.backend.backend import Backend, BackendCounters
from fgslam.backend.settings import BackendSettings
from fgslam.backend.update import BackendUpdate

__all__ = ["Backend", "BackendCounters", "BackendSettings", "BackendUpdate"]
