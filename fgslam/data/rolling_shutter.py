"""Rolling-shutter rectification: each frame re-rendered as the global-shutter image of its timestamp.

A rolling-shutter camera exposes row v at `t + readout * (r(v) - 1/2)`, r(v) the sensor row's centre as
a fraction of the height, so under fast rotation the rows of one image see the scene from orientations up
to `|omega| * readout` apart. Handheld 30 Hz video rotates at about 1 rad/s (TUM fr1/rpy: median 1.0,
90th percentile 1.65 rad/s), a skew of several pixels that flow-based geometry reads as translation and
depth, and that differs between two frames by the change of the angular velocity, so it grows with the
time between them. Rectified, every pixel of a frame looks along the ray it would have at the timestamp
(rotation only: the translation during one readout is sub-millimetre). Written here because OpenCV and
the libraries we use have no rolling-shutter model. A dataset transform: `fgslam.data.dataset_from_config`
applies it for `data.rolling_shutter` > 0, so tracking, mapping and evaluation all see rectified frames.

The angular velocities come from the given poses (`tracking.source` gt | file) or, for SLAM, from the
rotation that best explains the DIS flow between consecutive frames (`flow_angular_velocities`): handheld
parallax between two frames 33 ms apart is a fraction of a pixel, so a pure-rotation fit is accurate,
and it costs a few seconds per 200 frames instead of a second tracking pass.
"""
from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from fgslam.data.base import Camera, Frame, WrappedDataset
from fgslam.data.errors import DatasetError
from fgslam.data.pose_source import given_poses
from fgslam.errors import ConfigError
from fgslam.flow.dis import DISFlow

if TYPE_CHECKING:
    from fgslam.tracking.settings import TrackerSettings


def angular_velocities(timestamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N, 3) body-frame angular velocity (rad/s) of camera-to-world poses, by central differences
    (one-sided at the ends). Needs at least two poses at distinct times."""
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if len(timestamps) < 2 or poses.shape != (len(timestamps), 4, 4):
        raise ValueError(f"angular_velocities: expected N >= 2 timestamps and (N, 4, 4) poses, "
                         f"got {timestamps.shape} and {poses.shape}")
    rotations = Rotation.from_matrix(poses[:, :3, :3])
    before = np.maximum(np.arange(len(timestamps)) - 1, 0)
    after = np.minimum(np.arange(len(timestamps)) + 1, len(timestamps) - 1)
    dt = timestamps[after] - timestamps[before]
    if np.any(dt <= 0):
        raise ValueError("angular_velocities: timestamps must increase strictly")
    return (rotations[before].inv() * rotations[after]).as_rotvec() / dt[:, None]


def flow_rotation(flow: np.ndarray, confidence: np.ndarray, K: np.ndarray, step: int = 4, border: int = 16,
                  min_confidence: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix R_ba (rays of frame a into frame b) that best explains `flow` from a to b with every
    point at infinity, and the fit's residuals (px): a robust (Huber, 1 px) least-squares fit on a sparse
    grid of confident pixels (identity and no residuals when fewer than 20 are confident)."""
    height, width = flow.shape[:2]
    v, u = np.mgrid[border:height - border:step, border:width - border:step]
    keep = confidence[v, u] >= min_confidence
    if keep.sum() < 20:
        return np.eye(3), np.zeros(0)
    pixels = np.stack([u[keep], v[keep], np.ones(keep.sum())], axis=-1).astype(np.float64)
    targets = pixels[:, :2] + flow[v[keep], u[keep]]
    rays = pixels @ np.linalg.inv(K).T

    def residuals(rotvec):
        projected = (rays @ Rotation.from_rotvec(rotvec).as_matrix().T) @ K.T
        return (projected[:, :2] / projected[:, 2:3] - targets).ravel()

    fit = least_squares(residuals, np.zeros(3), loss="huber", f_scale=1.0)
    return Rotation.from_rotvec(fit.x).as_matrix(), np.linalg.norm(fit.fun.reshape(-1, 2), axis=1)


def readout_residual(dataset, omegas: np.ndarray, readout: float, pair_step: int = 2) -> float:
    """Mean residual (px) of pure-rotation fits to the flow between consecutive frames after rectifying
    them for `readout`: the self-calibration objective of `estimate_readout` (no GT needed)."""
    frames = RectifiedDataset(dataset, omegas, readout) if readout > 0 else dataset
    flow, K, residuals = DISFlow("medium", fb_check=False), dataset.camera.K, []
    for i in range(0, len(dataset) - 1, pair_step):
        result = flow(frames[i].image, frames[i + 1].image)
        residuals.append(flow_rotation(result.flow, result.confidence, K)[1])
    return float(np.concatenate(residuals).mean())


READOUT_CANDIDATES = tuple(np.arange(0.0, 0.0501, 0.005))     # estimate_readout's default: 0..50 ms in 5 ms steps


def estimate_readout(dataset, candidates=READOUT_CANDIDATES, progress: bool = True):
    """The readout (s) among `candidates` whose rectification best turns consecutive frames into pure
    rotations, and every candidate's residual: a GT-free calibration for handheld, rotation-dominated
    video (its parallax between two consecutive frames is a fraction of a pixel, so what a rotation
    cannot explain is mostly the rolling shutter and the flow's own noise)."""
    omegas = flow_angular_velocities(dataset, progress)
    table = {float(r): readout_residual(dataset, omegas, float(r))
             for r in tqdm(candidates, desc="rolling shutter: readouts", disable=not progress)}
    return min(table, key=table.get), table


def flow_angular_velocities(dataset, progress: bool = True) -> np.ndarray:
    """(N, 3) body angular velocities of `dataset`'s frames from DIS flow between consecutive frames, all
    at once (`FlowAngularVelocities` gives the same values frame by frame)."""
    rates = FlowAngularVelocities(dataset)
    steps = tqdm(range(len(dataset)), desc="rolling shutter: rotation rates", unit="frame", disable=not progress)
    return np.stack([rates[i] for i in steps])


class FlowAngularVelocities:
    """Frame i's body angular velocity (rad/s) from DIS flow between consecutive frames, computed when a
    frame first asks for it: the first frames of a run open at once, and a streaming run spreads the flow
    over its frame loop (where the mapping thread already works) instead of a pass over the whole video
    before the first frame.

    Chaining the pairwise rotations gives camera-to-world orientations, differentiated as in
    `angular_velocities` (frame i's rate averages its two neighbouring intervals), so frame i needs the
    chain up to frame i + 1. The chain is built in order under a lock (the mapping thread reads frames
    too), so every caller gets the values of the all-at-once pass."""

    def __init__(self, dataset):
        self._dataset, self._flow, self._K = dataset, DISFlow("medium", fb_check=False), dataset.camera.K
        self._timestamps = np.asarray(dataset.timestamps, dtype=np.float64)
        if len(self._timestamps) < 2:
            raise DatasetError(f"data.rolling_shutter: rotation rates from flow need at least 2 frames, got "
                               f"{len(self._timestamps)} (data.frames)")
        self._orientations = [np.eye(3)]
        self._last_image = None
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._timestamps)

    def __getitem__(self, index: int) -> np.ndarray:
        n = len(self._timestamps)
        before, after = max(index - 1, 0), min(index + 1, n - 1)
        poses = np.tile(np.eye(4), (2, 1, 1))
        with self._lock:
            while len(self._orientations) <= after:
                self._extend()
            poses[:, :3, :3] = self._orientations[before], self._orientations[after]
        return angular_velocities(self._timestamps[[before, after]], poses)[0]

    def _extend(self) -> None:
        i = len(self._orientations)
        previous = self._last_image if self._last_image is not None else self._dataset[i - 1].image
        image = self._dataset[i].image
        result = self._flow(previous, image)
        self._orientations.append(self._orientations[-1] @ flow_rotation(result.flow, result.confidence, self._K)[0].T)
        self._last_image = image


class RollingShutterRectifier:
    """Remaps images of `camera` (the preprocessed one) taken with `readout` seconds from the first sensor
    row to the last; `native` (the sensor's camera) maps image rows back to sensor rows, which is where
    the exposure time is defined (resizing and centre cropping keep rows in order, undistortion almost)."""

    def __init__(self, camera: Camera, native: Camera, readout: float):
        if not np.isfinite(readout) or readout < 0:
            raise ConfigError(f"data.rolling_shutter: expected a readout time in seconds >= 0, got {readout!r}")
        self.camera, self.readout = camera, float(readout)
        self._K, self._K_inv = camera.K, np.linalg.inv(camera.K)
        v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
        self._pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
        self._rays = self._pixels @ self._K_inv.T
        self._native_fy, self._native_cy, self._native_height = native.fy, native.cy, native.height
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def row_time(self, v: np.ndarray) -> np.ndarray:
        """Exposure time of image row(s) `v` relative to the timestamp (that of the middle sensor row)."""
        sensor_row = self._native_cy + (v - self.camera.cy) * self._native_fy / self.camera.fy
        return self.readout * ((sensor_row + 0.5) / self._native_height - 0.5)

    def source_pixels(self, omega: np.ndarray) -> np.ndarray:
        """(H, W, 2) where each rectified pixel's ray was recorded, for body angular velocity `omega`.

        At time offset dt the camera is R(t) Exp(omega dt), so the ray b (camera frame at t) appears as
        Exp(-omega dt) b; dt depends on the recorded row, found by fixed-point iteration from the
        rectified one (the shift is a few pixels; three steps converge to well under 0.01 px).
        """
        omega = np.asarray(omega, dtype=np.float64).reshape(3)
        last = self._last                   # read once: the mapping thread opens frames too
        if last is not None and np.array_equal(last[0], omega):
            return last[1]                  # a frame's image and depth share one map (~20 ms at 320x240)
        rate = float(np.linalg.norm(omega))
        if rate == 0.0 or self.readout == 0.0:
            source = self._pixels[..., :2].copy()
            self._last = (omega, source)
            return source
        # Rodrigues about the one axis omega / |omega|: only the angle differs between pixels
        axis = omega / rate
        rays = self._rays
        along = (rays @ axis)[..., None] * axis
        across, normal = rays - along, np.cross(axis, rays)
        rows = self._pixels[..., 1]
        for _ in range(3):
            angle = (-rate * self.row_time(rows))[..., None]
            pixels = (along + np.cos(angle) * across + np.sin(angle) * normal) @ self._K.T
            source = pixels[..., :2] / pixels[..., 2:3]
            rows = source[..., 1]
        self._last = (omega, source)
        return source

    def image(self, image: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The rectified image (bilinear; rows whose rays were recorded outside the frame repeat the edge)."""
        source = self.source_pixels(omega).astype(np.float32)
        return cv2.remap(image, source[..., 0], source[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def depth(self, depth: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """The rectified depth map: nearest neighbour, 0 (invalid) where the ray was recorded outside the
        frame. Values are moved, not re-projected: the rotation within a readout changes a point's depth by
        under 1% at the image edge."""
        source = self.source_pixels(omega).astype(np.float32)
        return cv2.remap(depth, source[..., 0], source[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)


class RectifiedDataset(WrappedDataset):
    """`dataset` whose frames come rectified (`RollingShutterRectifier.image` / `.depth`) with the per-frame
    angular velocities `omegas`: an (N, 3) array, or a `FlowAngularVelocities` that computes them as frames
    are read; everything else is the wrapped dataset's."""

    def __init__(self, dataset, omegas, readout: float):
        if isinstance(omegas, FlowAngularVelocities):
            if len(omegas) != len(dataset):
                raise ValueError(f"RectifiedDataset: expected rates for {len(dataset)} frames, got {len(omegas)}")
        else:
            omegas = np.asarray(omegas, dtype=np.float64)
            if omegas.shape != (len(dataset), 3):
                raise ValueError(f"RectifiedDataset: expected ({len(dataset)}, 3) angular velocities, "
                                 f"got {omegas.shape}")
        self._dataset, self._omegas = dataset, omegas
        self.rectifier = RollingShutterRectifier(dataset.camera, dataset.native_camera, readout)

    @property
    def omegas(self) -> np.ndarray:
        """(N, 3) angular velocities of every frame (computes the ones not read yet)."""
        return np.stack([self._omegas[i] for i in range(len(self))])

    def __getitem__(self, index: int) -> Frame:
        frame = self._dataset[index]
        omega = self._omegas[frame.index]
        depth = None if frame.depth is None else self.rectifier.depth(frame.depth, omega)
        return Frame(frame.index, frame.timestamp, self.rectifier.image(frame.image, omega), depth, frame.pose)


def rectified_dataset(dataset, readout: float, tracking: TrackerSettings):
    """`dataset` rectified for a rolling-shutter `readout` (`data.rolling_shutter`, seconds; 0 returns it
    unchanged).

    The angular velocities come from the given poses when `tracking.source` is gt | file, otherwise
    from the flow between consecutive frames, as the frames are read (`FlowAngularVelocities`;
    deterministic, so a run's evaluation re-derives the same ones)."""
    if readout == 0:
        return dataset
    RollingShutterRectifier(dataset.camera, dataset.native_camera, readout)   # validates the readout
    poses = given_poses(tracking, dataset)
    if poses is None:
        omegas = FlowAngularVelocities(dataset)
    else:
        omegas = angular_velocities(np.asarray(dataset.timestamps, dtype=np.float64), poses)
    return RectifiedDataset(dataset, omegas, readout)
