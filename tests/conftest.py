"""Where the tests find real data.

Two sources:
- `tests/data` (committed, see its README.md): 8 TUM fr1/rpy frames with their depth and GT (CC BY 4.0)
  and the PyDNet++ weights (Apache-2.0). Always present, so a fresh clone's tests run on real data.
- `../shared` beside the checkout (CI and developers have it, see its README.md): the 200 TUM frames,
  and what a non-commercial licence keeps out of the repository (Replica, KITTI, SPyNet weights).
  Tests that need it skip, saying what to place where, when it is absent.

Test modules import the paths, markers and helpers below (`from conftest import ...`).
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data"
SHARED = REPO.parent / "shared"

# committed subset: frames 0-7 of the shared 200 (same files), GT trimmed to their time range +-1 s
TUM_SUBSET = DATA / "tum" / "rgbd_dataset_freiburg1_rpy_frames000-007"
PYDNET = DATA / "weights" / "pydnet" / "optimized_pydnet++.tflite"

TUM_SHARED = SHARED / "data" / "tum" / "rgbd_dataset_freiburg1_rpy_frames000-199"
REPLICA = SHARED / "data" / "replica" / "office0_frames000-003"
OFFICE_MESH = SHARED / "data" / "replica" / "office0_mesh.ply"
SPYNET = SHARED / "weights" / "spynet"
KITTI_SNIPPET = SHARED / "data" / "kitti" / "odometry_snippet_straight"


def _needs(path: Path, what: str) -> pytest.MarkDecorator:
    rel = Path("..") / "shared" / path.relative_to(SHARED)
    return pytest.mark.skipif(not path.exists(),
                              reason=f"needs {rel}: place {what} there (see ../shared/README.md)")


needs_tum_shared = _needs(TUM_SHARED, "the first 200 frames of TUM RGB-D fr1/rpy (TUM layout)")
needs_replica = _needs(REPLICA, "the 4 Replica office0 frames in the NICE-SLAM layout "
                                "(non-commercial licence, not in the repository)")
needs_office_mesh = _needs(OFFICE_MESH, "the decimated Replica office0 GT mesh "
                                        "(non-commercial licence, not in the repository)")
needs_kitti = _needs(KITTI_SNIPPET, "the 51-frame KITTI odometry snippet (non-commercial licence, "
                                    "not in the repository)")
needs_spynet = _needs(SPYNET / "modelL6_F.t7", "the SPyNet weights modelL1_F.t7..modelL6_F.t7 "
                                               "(non-commercial licence, not in the repository)")


def mapper_config(*changed: dict, **changes):
    """configs/base.yaml's mapper settings with the keys of `changed` and `changes` replaced, in that order
    (mapping/ keeps no defaults of its own)."""
    from fgslam.config import load_config
    from fgslam.settings import settings_from
    from mapping.config import MapperConfig
    section = load_config()["mapping"]
    for update in (*changed, changes):
        section.update(update)
    return settings_from(section, MapperConfig, "mapping")


def tum_sources(subset, shared):
    """Parameters of a test run on both TUM sources: `subset` and `shared` are tuples of the test's
    arguments after the folder (expected values for that source); the shared one skips when absent."""
    return [pytest.param(TUM_SUBSET, *subset, id="tum-subset"),
            pytest.param(TUM_SHARED, *shared, id="tum-shared", marks=needs_tum_shared)]

