"""Rolling-shutter rectification: angular velocities from poses, and a rendered rolling-shutter image
rectified back onto the global-shutter image of the same instant."""
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgslam.config import load_config
from fgslam.data.base import Camera, Frame
from fgslam.data.rolling_shutter import (
    FlowAngularVelocities,
    RectifiedDataset,
    RollingShutterRectifier,
    angular_velocities,
    estimate_readout,
    flow_angular_velocities,
    rectified_dataset,
)
from fgslam.tracking.settings import TrackerSettings

CAMERA = Camera(200.0, 200.0, 79.5, 59.5, 160, 120)
OMEGA = np.array([0.4, -1.5, 0.3])          # rad/s, body frame: a fast handheld pan
READOUT = 0.03


def sky(rays: np.ndarray) -> np.ndarray:
    """A smooth texture on the sphere of directions (a scene at infinity: only rotation moves it)."""
    d = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    return (0.5 + 0.25 * np.sin(45 * d[..., 0] + 10 * d[..., 1]) * np.cos(35 * d[..., 1])).astype(np.float32)


def pixel_rays(camera: Camera) -> np.ndarray:
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(camera.K).T


def render_rolling_shutter(camera: Camera, omega, readout) -> np.ndarray:
    """Row v exposed at dt(v) = readout ((v + 1/2) / H - 1/2): its rays, in the camera frame at the timestamp, are
    Exp(omega dt) applied to the pixel rays."""
    rays = pixel_rays(camera)
    dt = readout * ((np.arange(camera.height) + 0.5) / camera.height - 0.5)
    rotations = Rotation.from_rotvec(dt[:, None] * omega).as_matrix()          # (H, 3, 3)
    return sky(np.einsum("hij,hwj->hwi", rotations, rays))


def test_angular_velocities_of_a_constant_rate_rotation_are_exact():
    t = np.linspace(0.0, 1.0, 31) ** 1.2               # uneven sampling
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    start = Rotation.from_rotvec([0.2, 0.1, -0.3])
    poses[:, :3, :3] = (start * Rotation.from_rotvec(t[:, None] * OMEGA)).as_matrix()
    np.testing.assert_allclose(angular_velocities(t, poses), np.tile(OMEGA, (len(t), 1)), atol=1e-9)
    with pytest.raises(ValueError, match="increase"):
        angular_velocities(np.zeros(3), poses[:3])


def test_rectification_recovers_the_global_shutter_image():
    recorded = render_rolling_shutter(CAMERA, OMEGA, READOUT)
    global_shutter = sky(pixel_rays(CAMERA))
    rectified = RollingShutterRectifier(CAMERA, CAMERA, READOUT).image(recorded, OMEGA)
    inner = (slice(12, -12), slice(12, -12))           # rows near the border sample outside the image
    before = np.abs(recorded - global_shutter)[inner].mean()
    after = np.abs(rectified - global_shutter)[inner].mean()
    assert before > 0.02                               # the skew is visible: a few pixels at the top and bottom
    assert after < 0.05 * before                       # bilinear resampling error only
    # The middle row is exposed at the timestamp, so it barely moves.
    source = RollingShutterRectifier(CAMERA, CAMERA, READOUT).source_pixels(OMEGA)
    middle = CAMERA.height // 2
    assert np.abs(source[middle, :, 1] - middle).max() < 0.2
    assert np.abs(source[0, :, 0] - np.arange(CAMERA.width)).mean() > 3.0


def test_wrong_sign_of_the_readout_makes_it_worse():
    recorded = render_rolling_shutter(CAMERA, OMEGA, READOUT)
    global_shutter = sky(pixel_rays(CAMERA))
    inner = (slice(12, -12), slice(12, -12))
    wrong = RollingShutterRectifier(CAMERA, CAMERA, READOUT).image(recorded, -OMEGA)
    assert np.abs(wrong - global_shutter)[inner].mean() > 1.5 * np.abs(recorded - global_shutter)[inner].mean()


def test_sensor_rows_come_from_the_native_camera():
    """A 2x downscaled image (as the preprocessing makes it): its middle is the sensor's middle, exposed at
    the timestamp, and its first row covers sensor rows 0-1, exposed half a readout (less a row) before."""
    small = CAMERA.scaled(0.5, 0.5)
    rectifier = RollingShutterRectifier(small, CAMERA, READOUT)
    assert abs(rectifier.row_time(np.array((small.height - 1) / 2))) < 1e-12
    assert rectifier.row_time(np.array(0.0)) == pytest.approx(-READOUT * (0.5 - 1.0 / CAMERA.height))


class _Frames:
    """A minimal dataset turning at the rate OMEGA, GT poses included: each frame is the rolling-shutter
    image of the sky (or, with `readout=0`, its global-shutter image) at the frame's orientation."""

    def __init__(self, n=5, readout=READOUT):
        self.camera = self.native_camera = CAMERA
        self.name, self.path = "sky", "memory"
        self.timestamps = np.arange(n) / 30.0
        self.poses = np.tile(np.eye(4), (n, 1, 1))
        self.poses[:, :3, :3] = Rotation.from_rotvec(self.timestamps[:, None] * OMEGA).as_matrix()
        self.readout = readout

    def __len__(self):
        return len(self.timestamps)

    def __getitem__(self, i):
        rays = pixel_rays(CAMERA)
        dt = self.readout * ((np.arange(CAMERA.height) + 0.5) / CAMERA.height - 0.5)
        row_rotations = Rotation.from_rotvec(dt[:, None] * OMEGA).as_matrix()
        world = np.einsum("ij,hjk,hwk->hwi", self.poses[i, :3, :3], row_rotations, rays)
        image = np.repeat(sky(world)[..., None], 3, axis=-1)
        return Frame(i, float(self.timestamps[i]), image, None, self.poses[i])

    def gt_poses(self):
        return self.poses


def test_rectified_dataset_uses_given_poses_and_readout_zero_changes_nothing():
    frames = _Frames()
    tracking = TrackerSettings.from_config({**load_config()["tracking"], "source": "gt"})
    assert rectified_dataset(frames, 0.0, tracking) is frames
    rectified = rectified_dataset(frames, READOUT, tracking)
    assert isinstance(rectified, RectifiedDataset) and len(rectified) == len(frames)
    np.testing.assert_allclose(rectified.omegas, np.tile(OMEGA, (len(frames), 1)), atol=1e-9)
    inner = (slice(12, -12), slice(12, -12))
    global_shutter = _Frames(readout=0.0)[2].image[..., 0]
    assert np.abs(rectified[2].image[..., 0] - global_shutter)[inner].mean() < 0.002
    assert rectified.camera is CAMERA and rectified[2].timestamp == frames[2].timestamp


def test_a_negative_readout_is_a_clear_error():
    with pytest.raises(ValueError, match="data.rolling_shutter"):
        RollingShutterRectifier(CAMERA, CAMERA, -0.01)


def test_rotation_rates_from_flow_match_the_true_rate():
    """The SLAM path: no poses, the rates come from DIS flow between consecutive frames."""
    omegas = flow_angular_velocities(_Frames(n=6, readout=0.0), progress=False)
    np.testing.assert_allclose(omegas, np.tile(OMEGA, (6, 1)), atol=0.01 * np.linalg.norm(OMEGA))


def test_rotation_rates_computed_as_frames_are_read_equal_the_whole_pass():
    """A streaming run reads frame i's rate when it opens frame i (`FlowAngularVelocities`): in any order of
    reads, from two threads at once, the values are those of the pass over the whole video."""
    frames = _Frames(n=6, readout=0.0)
    whole = flow_angular_velocities(frames, progress=False)
    lazy = FlowAngularVelocities(frames)
    reads = [4, 0, 5, 2]
    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(lambda i: lazy[i], reads))
    for i, omega in zip(reads, got):
        np.testing.assert_array_equal(omega, whole[i])
    rectified = RectifiedDataset(frames, FlowAngularVelocities(frames), READOUT)
    np.testing.assert_array_equal(rectified.omegas, whole)


def test_a_run_with_a_readout_rectifies_what_it_tracks_and_evaluates(tmp_path):
    """`fgslam run` end to end with `data.rolling_shutter` set: the run and its evaluation both open the
    rectified frames (their rates from flow, as in SLAM). The scene is global-shutter, so a short readout
    only perturbs it: the trajectory stays close (3.8 cm without, 4.2 cm with, static camera 53 cm)."""
    import json

    from fgslam.config import CONFIG_DIR, load_config
    from fgslam.data import dataset_from_config
    from fgslam.data.synth import generate
    from fgslam.pipeline import run

    scene = generate(tmp_path / "scene", frames=24, size=(128, 96), seed=1)
    overrides = [f"data.path={scene}", f"out={tmp_path / 'run'}", "data.rolling_shutter=0.005", "tracking.warmup=4",
                 "viz.rerun=off"]
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", overrides)
    dataset = dataset_from_config(cfg)
    assert isinstance(dataset, RectifiedDataset) and np.abs(dataset.omegas).max() > 0.5
    assert not np.array_equal(dataset[8].image, dataset._dataset[8].image)
    run_dir = run(cfg, tracking_only=True, progress=False)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["ate_rmse_m"] < 0.15 * metrics["ate_static_m"]
    assert "rolling_shutter: 0.005" in (run_dir / "config.yaml").read_text()
    with pytest.raises(ValueError, match="data.rolling_shutter"):
        dataset_from_config(load_config(CONFIG_DIR / "synthetic.yaml", overrides[:1] + ["data.rolling_shutter=-1"]))


def test_readout_is_recovered_from_the_video_alone():
    frames = _Frames(n=6)                          # rendered with READOUT = 30 ms
    best, table = estimate_readout(frames, (0.0, 0.015, 0.03, 0.045), progress=False)
    assert best == pytest.approx(READOUT)
    assert table[0.0] > table[0.015] > 1.1 * table[READOUT] and table[0.045] > 1.1 * table[READOUT]
