"""The rerun recording, read back with rerun's own RRD reader, and `fgslam view` opening it."""
import subprocess
import sys

import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from fgslam.cli import main
from fgslam.fusion.fuse import FusedDepth
from fgslam.viz import RerunLogger
from fgslam.viz.recording import ELLIPSOID_SIGMAS


def entity_row_counts(path) -> dict[str, int]:
    """Rows logged per entity path in a recording (read back with rerun's own RRD reader)."""
    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            entity = chunk.entity_path.lstrip("/")
            counts[entity] = counts.get(entity, 0) + chunk.num_rows
    return counts


def _gaussians(rng, n):
    """Random Gaussians as the session hands them over: centres, scales, unit wxyz quaternions, opacities, RGB."""
    quats = rng.normal(size=(n, 4))
    return (rng.random((n, 3)), rng.uniform(0.01, 0.1, (n, 3)), quats / np.linalg.norm(quats, axis=1, keepdims=True),
            rng.random(n), rng.random((n, 3)))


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
        logger.map(k, *_gaussians(rng, 200))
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


def _logged(path, entity: str) -> dict[str, list]:
    """The components of the one row logged at `entity` (component name -> its values)."""
    chunks = [c for c in RrdReader(path).stream() if c.entity_path == f"/{entity}" and not c.is_static]
    assert len(chunks) == 1 and chunks[0].num_rows == 1, entity
    batch = chunks[0].to_record_batch()
    return {name.split(":")[-1]: batch.column(name).to_pylist()[0] for name in batch.schema.names if ":" in name}


def test_map_is_the_most_opaque_gaussians_as_ellipsoids(tmp_path):
    rng = np.random.default_rng(1)
    means, scales, quats, opacities, colors = _gaussians(rng, 300)
    opacities[:40] = 0.05                                    # nearly transparent: never logged
    quats[40] = [np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]   # 45 degrees about z, wxyz
    opacities[40] = 0.999
    logger = RerunLogger("save", tmp_path, (30.0, 30.0, 16.0, 12.0), (32, 24), max_points=100)
    logger.map(4, means, scales, quats, opacities, colors)
    logger.close()
    logged = _logged(tmp_path / "recording.rrd", "world/map")

    expected = np.sort(np.argsort(-opacities)[:100])          # the 100 most opaque, in map order
    assert opacities[expected].min() > 0.05
    np.testing.assert_allclose(logged["centers"], means[expected], rtol=1e-6)
    np.testing.assert_allclose(logged["half_sizes"], ELLIPSOID_SIGMAS * scales[expected], rtol=1e-6)
    row = int(np.flatnonzero(expected == 40)[0])
    np.testing.assert_allclose(logged["quaternions"][row], Rotation.from_euler("z", 45, degrees=True).as_quat(),
                               atol=1e-6)                    # rerun's xyzw, from scipy independently
    rgba = np.array(logged["colors"], np.uint32)
    unpacked = np.stack([(rgba >> shift) & 0xFF for shift in (24, 16, 8)], axis=1)
    np.testing.assert_allclose(unpacked, colors[expected] * 255, atol=1)
    assert logged["fill_mode"] == [3]                        # FillMode.Solid


def test_recording_carries_its_blueprint(tmp_path):
    RerunLogger("save", tmp_path, (30.0, 30.0, 16.0, 12.0), (32, 24)).close()
    reader = RrdReader(tmp_path / "recording.rrd")
    (store,) = reader.blueprints()
    views = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        for name in ("ViewBlueprint:class_identifier", "ViewBlueprint:space_origin"):
            if name in batch.schema.names:
                views.setdefault(chunk.entity_path, {})[name.split(":")[1]] = batch.column(name).to_pylist()[0][0]
    origins = {(v["class_identifier"], v["space_origin"]) for v in views.values()}
    assert {("3D", "world"), ("2D", "world/camera/image"), ("2D", "keyframes/image"),
            ("2D", "keyframes/proxy_depth"), ("TimeSeries", "timings")} <= origins


def test_view_starts_rerun_through_this_interpreter_without_the_venv_on_path(tmp_path, monkeypatch):
    (tmp_path / "recording.rrd").write_bytes(b"")
    monkeypatch.setenv("PATH", "/usr/bin:/bin")               # an unactivated venv: no `rerun` on PATH
    monkeypatch.setenv("DISPLAY", ":0")
    launched = []
    monkeypatch.setattr(subprocess, "run", lambda command, **_: launched.append(command))
    assert main(["view", str(tmp_path)]) == 0
    (command,) = launched
    assert command[0] == sys.executable and command[-1] == str(tmp_path / "recording.rrd")
    monkeypatch.undo()
    version = subprocess.run([*command[:-1], "--version"], env={"PATH": "/usr/bin:/bin"}, capture_output=True,
                             text=True, timeout=60)
    assert version.returncode == 0 and version.stdout.startswith("rerun-cli 0."), version


def test_view_without_a_display_says_how_to_look(tmp_path, monkeypatch, capsys):
    (tmp_path / "recording.rrd").write_bytes(b"")
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(subprocess, "run", lambda *_, **__: pytest.fail("no window without a display"))
    assert main(["view", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"fgslam view {tmp_path} --web" in out and f"rerun {tmp_path / 'recording.rrd'}" in out
