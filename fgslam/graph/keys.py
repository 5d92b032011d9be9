"""GTSAM keys of the SLAM problem's variables, shared by the frontend, the backend and graph plug-ins."""
import gtsam


def pose_key(i: int) -> int:
    """Keyframe i's pose T_wc (gtsam.Pose3)."""
    return gtsam.symbol("x", i)


def scale_key(i: int) -> int:
    """Keyframe i's mono-prior scale/shift [theta, gamma] (2-vector)."""
    return gtsam.symbol("s", i)
