import numpy as np

from fgslam.fusion import FusedDepth
from fgslam.viz import RerunLogger, entity_row_counts


def test_recording_reads_back_with_expected_entities(tmp_path):
    h, w = 24, 32
    logger = RerunLogger("save", tmp_path, (30.0, 30.0, 16.0, 12.0), (w, h), image_stride=2, max_points=50)
    rng = np.random.default_rng(0)
    poses = [np.eye(4) for _ in range(3)]
    for k, pose in enumerate(poses):
        pose[0, 3] = 0.1 * k
        image = rng.random((h, w, 3)).astype(np.float32)
        fused = FusedDepth(depth=np.full((h, w), 2.0, np.float32), count=np.full((h, w), 2), n_key=2,
                           w_mv=np.ones((h, w), np.float32), mv_depth=np.full((h, w), 2.0, np.float32),
                           mono_depth=None)
        logger.frame(k, pose, image)
        logger.keyframe(k, image, fused)
        logger.map(k, rng.random((200, 3)), rng.random((200, 3)))
        logger.trajectory(k, np.stack([p[:3, 3] for p in poses[: k + 1]]))
        logger.graph(k, np.stack([p[:3, 3] for p in poses]), [(0, 1), (1, 2)] if k else [])
        logger.timings(k, {"tracking": 0.1 * k})
    logger.close()
    path = tmp_path / "recording.rrd"
    assert path.exists() and not (tmp_path / ".recording.rrd.partial").exists()
    counts = entity_row_counts(path)
    for entity in ["world/camera", "keyframes/image", "keyframes/proxy_depth", "keyframes/count", "keyframes/w_mv",
                   "keyframes/mv_depth", "world/map", "world/trajectory/estimate", "timings/tracking"]:
        assert counts.get(entity) == 3, (entity, counts.get(entity))
    assert counts.get("world/camera/image") == 6   # pinhole + image per frame
    assert counts.get("world/graph/edges") == 2
