"""OpenCV's DIS optical flow (Kroeger et al., ECCV 2016): fast, CPU-only, needs no weights."""

from __future__ import annotations

import cv2
import numpy as np

from fgslam.errors import ConfigError
from fgslam.flow.base import FlowEstimator
from fgslam.pixels import to_pixels

PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    "fine": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
# "fine" matches patches at full resolution (OpenCV's presets stop at 1/2 or 1/4 of the image), every 4th pixel,
# and leaves out the variational refinement: the tracker averages the flow over each grid block anyway
# (fgslam.graph.grid.pool_flow), and the refinement's smoothness term drags the flow across depth edges,
# where the parallax is measured. Synthetic 120 frames: ATE 1.05 -> 0.56 cm; TUM fr1/rpy: 1.63 -> 1.29 cm,
# rotation 1.61 -> 1.40 deg; the synthetic run takes 46 s against medium's 42 s (docs/RESULTS.md).
PRESET_CHANGES = {"fine": {"setFinestScale": 0, "setPatchStride": 4, "setVariationalRefinementIterations": 0}}


def _gray_u8(image: np.ndarray) -> np.ndarray:
    """DIS works on 8-bit grayscale."""
    return cv2.cvtColor(to_pixels(image), cv2.COLOR_RGB2GRAY)


class DISFlow(FlowEstimator):
    """DIS with an OpenCV preset.

    An initial flow seeds DIS's coarse-to-fine search, which is what lets it follow motions far
    beyond its pyramid's reach. OpenCV's ``DISOpticalFlow.calc`` takes a flow argument of the
    image's size and type CV_32FC2 as its initial flow (there is no separate switch in the Python
    API), and allocates a fresh one when given None.

    Every call uses a fresh DIS object: OpenCV's (4.x) carries state from an earlier seeded call into
    a later call given None, so an unseeded flow depended on the previous, unrelated pair (TUM
    fr1/rpy: after one seeded call a third of the pixels moved by > 1 px, some by 51 px). Creating
    one costs ~5 ms.
    """

    name = "dis"

    def __init__(self, preset: str = "fine", fb_check: bool = True):
        super().__init__(fb_check)
        if preset not in PRESETS:
            raise ConfigError(f"dis flow: unknown preset {preset!r} (tracking.flow_preset); "
                              f"expected one of {sorted(PRESETS)}")
        self.preset = preset

    def _estimate(self, img1, img2, init_flow):
        flow = None if init_flow is None else init_flow.copy()
        dis = cv2.DISOpticalFlow_create(PRESETS[self.preset])
        for setter, value in PRESET_CHANGES.get(self.preset, {}).items():
            getattr(dis, setter)(value)
        return dis.calc(_gray_u8(img1), _gray_u8(img2), flow).astype(np.float32)
