"""The dataset contract every reader fulfils: a native camera, per-frame timestamps and optional GT,
lazy frame loading, and one preprocessing chain (undistort -> resize -> centre crop) that keeps the
intrinsics of the image the caller gets."""

from __future__ import annotations

import copy
import dataclasses
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from fgslam.data.errors import DatasetError
from fgslam.pixels import from_pixels

LOG = logging.getLogger(__name__)


CORNER_PIXEL_CENTRE = 0.5
"""Where pixel (0, 0)'s centre is for COLMAP, nerfstudio, gsplat and the rasterizer, whose image corner is (0, 0):
fgslam's `Camera` (and OpenCV) put it at (0, 0), so their cx, cy are this much larger."""


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels (pixel centres at integers).
    ``estimated``: nobody gave them (``data.intrinsics: auto``): a guess the run replaces by its own estimate
    (fgslam/tracking/self_calibration.py)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    estimated: bool = False

    def __post_init__(self):
        # Plain Python numbers, whether they came from YAML, JSON or OpenCV's numpy matrices.
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)

    def scaled(self, sx: float, sy: float) -> Camera:
        """Camera of the image resized by ``(sx, sy)``. Pixel centres map as ``(u + 0.5) s - 0.5``, the
        convention of cv2.resize and of average pooling (a stride-8 grid is ``scaled(1/8, 1/8)``)."""
        return dataclasses.replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(round(self.width * sx)),
            height=int(round(self.height * sy)),
        )

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Camera:
        """Camera of the ``width`` x ``height`` window whose top-left pixel is ``(x0, y0)``."""
        return dataclasses.replace(self, cx=self.cx - x0, cy=self.cy - y0, width=width, height=height)

    def with_focal_scale(self, scale: float) -> Camera:
        """The same camera with both focal lengths times ``scale``: what a focal-length estimate changes."""
        return dataclasses.replace(self, fx=self.fx * scale, fy=self.fy * scale)


@dataclass
class Frame:
    """One preprocessed frame: RGB float32 HxWx3 in [0, 1], GT depth in metres (0 = invalid) and GT
    pose ``T_wc`` when the dataset has them."""

    index: int
    timestamp: float
    image: np.ndarray
    depth: np.ndarray | None
    pose: np.ndarray | None


def parse_frame_range(spec: str | None, count: int, source: str | Path) -> np.ndarray:
    """Indices selected by ``"A:B[:S]"`` (Python slice rules, A and B optional, no negatives)."""
    if spec is None:
        return np.arange(count)
    indices = np.arange(count)[frame_slice(spec)]
    if len(indices) == 0:
        raise DatasetError(f"data.frames={spec!r} selects no frames of {source} ({count} frames)")
    return indices


def frame_slice(spec: str) -> slice:
    """The slice ``"A:B[:S]"`` means (DatasetError naming data.frames unless it is one, without negatives)."""
    parts = spec.split(":") if isinstance(spec, str) else []
    try:
        if not 2 <= len(parts) <= 3:
            raise ValueError
        start, stop, step = (int(p) if p.strip() else None for p in parts + [""] * (3 - len(parts)))
    except ValueError:
        raise DatasetError(
            f"data.frames={spec!r}: expected a quoted string 'A:B' or 'A:B:S' of integers"
        ) from None
    if any(v is not None and v < 0 for v in (start, stop)) or (step is not None and step <= 0):
        raise DatasetError(f"data.frames={spec!r}: A and B must be >= 0 and S > 0")
    return slice(start, stop, step)


def read_rgb(path: Path) -> np.ndarray:
    """RGB uint8 HxWx3 of any format OpenCV reads (grey and 16-bit images are converted)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: cannot read image (missing or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path: Path, scale: float) -> np.ndarray:
    """Depth in metres (float32, 0 = invalid) from a 16-bit PNG storing ``depth * scale``."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise DatasetError(f"{path}: cannot read depth image (expected a single-channel 16-bit PNG)")
    return raw.astype(np.float32) / np.float32(scale)


CAMERA_YAML_KEYS = {"fx", "fy", "cx", "cy", "width", "height", "model", "distortion"}


def read_camera_yaml(path: Path) -> tuple[Camera, Distortion | None]:
    """Camera and distortion from ``camera.yaml`` (keys fx fy cx cy width height [model] [distortion]: ``model``
    pinhole, the default, or fisheye, how ``distortion`` reads)."""
    try:
        spec = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise DatasetError(f"{path}: cannot parse camera file ({type(error).__name__})") from None
    if not isinstance(spec, dict):
        raise DatasetError(f"{path}: expected a mapping with keys {sorted(CAMERA_YAML_KEYS)}")
    unknown = sorted(set(spec) - CAMERA_YAML_KEYS)
    missing = sorted(CAMERA_YAML_KEYS - {"model", "distortion"} - set(spec))
    if unknown or missing:
        raise DatasetError(f"{path}: unknown keys {unknown} / missing keys {missing}")
    try:
        camera = Camera(*(float(spec[k]) for k in ("fx", "fy", "cx", "cy")), int(spec["width"]), int(spec["height"]))
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: fx fy cx cy must be numbers and width height integers") from None
    model = check_model(spec.get("model", "pinhole"), f"{path}: model", spec.get("distortion"), f"{path}: distortion")
    return camera, check_distortion(spec.get("distortion"), f"{path}: distortion", model)


AUTO = "auto"
GUESS_FOCAL = 0.8
"""The starting focal length of ``data.intrinsics: auto`` as a fraction of the larger image side (a 64 deg
field of view: phones at 1x, Kinects, webcams lie within 20% of it); the estimate searches far beyond it."""


def guessed_camera(width: int, height: int) -> Camera:
    """The starting camera of ``data.intrinsics: auto``: square pixels, principal point at the image centre."""
    focal = GUESS_FOCAL * max(width, height)
    return Camera(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, width, height, estimated=True)


def check_intrinsics(values, width: int, height: int, key: str = "data.intrinsics") -> Camera:
    """Camera from ``[fx, fy, cx, cy]`` given in a config or on the command line, or ``auto`` (estimated)."""
    if values == AUTO:
        return guessed_camera(width, height)
    try:
        fx, fy, cx, cy = (float(v) for v in values)
    except (TypeError, ValueError):
        raise DatasetError(f"{key}={values!r}: expected [fx, fy, cx, cy] or auto") from None
    if fx <= 0 or fy <= 0:
        raise DatasetError(f"{key}={values!r}: focal lengths must be positive")
    return Camera(fx, fy, cx, cy, width, height)


CAMERA_MODELS = {"pinhole": (4, 5, 8, 12, 14), "fisheye": (4,)}
"""Lens models and how many coefficients each takes: ``pinhole`` OpenCV's radial-tangential k1 k2 p1 p2 [k3 [k4 k5
k6 [s1 s2 s3 s4 [tx ty]]]], ``fisheye`` Kannala-Brandt k1 k2 k3 k4 (cv2.fisheye: Kalibr's equidistant, COLMAP's
OPENCV_FISHEYE)."""
COEFFICIENTS = {"pinhole": "[k1, k2, p1, p2, k3]", "fisheye": "[k1, k2, k3, k4]"}


@dataclass(frozen=True, eq=False)
class Distortion:
    """A native camera's lens model (a ``CAMERA_MODELS`` name) and its coefficients. A fisheye is never a pinhole,
    even with all coefficients zero (the equidistant projection, r = f theta)."""

    model: str
    coefficients: np.ndarray

    @property
    def is_identity(self) -> bool:
        return self.model == "pinhole" and not np.any(self.coefficients)


def check_model(model, key: str, distortion, distortion_key: str) -> str:
    """A lens model name; a fisheye needs its coefficients (``distortion``, given under ``distortion_key``)."""
    if model not in CAMERA_MODELS:
        raise DatasetError(f"{key}={model!r}: expected {' or '.join(CAMERA_MODELS)}")
    if model == "fisheye" and distortion is None:
        raise DatasetError(f"{distortion_key} is not set: a fisheye camera needs its {COEFFICIENTS[model]}")
    return model


def distortion_of(values, key: str = "data.distortion", model: str = "pinhole") -> Distortion | None:
    """The ``model`` distortion of coefficients given in a config or a file (None: none given), or a
    ``Distortion`` checked before."""
    if values is None or isinstance(values, Distortion):
        return values
    try:
        coefficients = np.asarray([float(v) for v in values], dtype=np.float64)
        if not np.all(np.isfinite(coefficients)):
            raise ValueError
    except (TypeError, ValueError):
        raise DatasetError(f"{key}={values!r}: expected a list of numbers {COEFFICIENTS[model]}") from None
    counts = CAMERA_MODELS[model]
    if len(coefficients) not in counts:
        expected = ", ".join(map(str, counts[:-1])) + f" or {counts[-1]}" if len(counts) > 1 else str(counts[0])
        raise DatasetError(f"{key}={values!r}: expected {expected} {model} coefficients {COEFFICIENTS[model]}, "
                           f"got {len(coefficients)}")
    return Distortion(model, coefficients)


def check_distortion(values, key: str = "data.distortion", model: str = "pinhole") -> Distortion | None:
    """``distortion_of``, and None where there is nothing to undistort (a pinhole's coefficients all zero)."""
    distortion = distortion_of(values, key, model)
    return None if distortion is None or distortion.is_identity else distortion


def check_size(size) -> tuple[int, int] | int | None:
    """``data.size`` as ``(W, H)``, a pixel budget (int: ``data.pixels``), or None to keep the native size."""
    if size is None:
        return None
    if isinstance(size, int) and not isinstance(size, bool):
        if size <= 0:
            raise DatasetError(f"data.pixels={size}: expected a positive pixel count")
        return size
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        raise DatasetError(f"data.size={size!r}: expected [W, H]") from None
    if width <= 0 or height <= 0:
        raise DatasetError(f"data.size={size!r}: W and H must be positive")
    return width, height


CROP_WARNING = 0.02        # warn when data.size crops more than this fraction of the frame


def budget_size(width: int, height: int, pixels: int) -> tuple[int, int]:
    """The size of about `pixels` pixels with the aspect ratio of `width` x `height`: own footage keeps its
    field of view (rounding crops under a pixel)."""
    scale = (pixels / (width * height)) ** 0.5
    return max(1, round(width * scale)), max(1, round(height * scale))


def fisheye_pinhole(native: Camera, coefficients: np.ndarray) -> np.ndarray:
    """K of the widest pinhole view of a fisheye about its principal point (focal lengths in its ratio) whose border
    pixels, and so all pixels inside them, project inside the native image: bisection on the focal scale, each
    trial projecting the border through the lens (cv2.fisheye.distortPoints, which never has to invert it)."""
    w, h = native.width, native.height
    u, v = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
    border = np.concatenate([np.c_[u, np.zeros(w)], np.c_[u, np.full(w, h - 1.0)], np.c_[np.zeros(h), v],
                             np.c_[np.full(h, w - 1.0), v]])
    principal, focal = np.array([native.cx, native.cy]), np.array([native.fx, native.fy])

    def sees_inside(scale: float) -> bool:
        rays = ((border - principal) / (focal * scale)).reshape(-1, 1, 2)
        pixels = cv2.fisheye.distortPoints(rays, native.K, coefficients).reshape(-1, 2)
        return bool(np.all((pixels >= -1e-3) & (pixels <= np.array([w - 1, h - 1]) + 1e-3)))

    low, high = 0.05, 20.0          # the focal scale: far wider and far narrower than any lens
    if not sees_inside(high):
        raise DatasetError(f"principal point ({native.cx}, {native.cy}) lies outside the {w}x{h} fisheye image")
    for _ in range(40):
        middle = (low * high) ** 0.5
        low, high = (low, middle) if sees_inside(middle) else (middle, high)
    return np.array([[native.fx * high, 0.0, native.cx], [0.0, native.fy * high, native.cy], [0.0, 0.0, 1.0]])


def undistortion(native: Camera, distortion: Distortion) -> tuple[Camera, tuple[np.ndarray, np.ndarray]]:
    """The distortion-free pinhole camera of the native size whose every pixel sees valid input, and the remap
    maps into the native image: OpenCV's inner rectangle for the pinhole model, ``fisheye_pinhole`` for a fisheye."""
    w, h = native.width, native.height
    if distortion.model == "fisheye":
        K_new = fisheye_pinhole(native, distortion.coefficients)
        maps = cv2.fisheye.initUndistortRectifyMap(native.K, distortion.coefficients, np.eye(3), K_new, (w, h),
                                                   cv2.CV_32FC1)
    else:
        K_new, _ = cv2.getOptimalNewCameraMatrix(native.K, distortion.coefficients, (w, h), 0.0, (w, h))
        maps = cv2.initUndistortRectifyMap(native.K, distortion.coefficients, None, K_new, (w, h), cv2.CV_32FC1)
    return Camera(K_new[0, 0], K_new[1, 1], K_new[0, 2], K_new[1, 2], w, h), maps


class Preprocessor:
    """Undistort (distortion-free pinhole whose every pixel sees valid input), then resize so the image
    covers ``size`` while keeping its aspect, then centre-crop (a warning says how much, when it is more
    than a sliver); an int ``size`` is a pixel budget at the native aspect. ``camera`` is the result's."""

    def __init__(self, native: Camera, distortion: Distortion | None = None, size: tuple[int, int] | None = None):
        self.native = native
        camera = native
        self._maps = None
        if distortion is not None:
            camera, self._maps = undistortion(native, distortion)
        self._resized = None
        self._crop = (0, 0)
        if isinstance(size, int):
            size = budget_size(camera.width, camera.height, size)
        if size is not None and size != (camera.width, camera.height):
            width, height = size
            scale = max(width / camera.width, height / camera.height)
            resized_w = max(width, int(round(camera.width * scale)))
            resized_h = max(height, int(round(camera.height * scale)))
            cropped = 1.0 - width * height / (resized_w * resized_h)
            if cropped > CROP_WARNING:
                LOG.warning("data.size=[%d, %d] crops %.0f%% of the %dx%d frames (another aspect ratio); "
                            "data.pixels=%d keeps all of it", width, height, 100 * cropped, camera.width,
                            camera.height, width * height)
            self._resized = (resized_w, resized_h)
            self._crop = ((resized_w - width) // 2, (resized_h - height) // 2)
            camera = camera.scaled(resized_w / camera.width, resized_h / camera.height).cropped(*self._crop, width,
                                                                                                height)
        self.camera = camera

    def _apply(self, array: np.ndarray, remap_mode: int, resize_mode: int) -> np.ndarray:
        if self._maps is not None:
            array = cv2.remap(array, *self._maps, remap_mode, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if self._resized is not None:
            array = cv2.resize(array, self._resized, interpolation=resize_mode)
            x0, y0 = self._crop
            array = array[y0 : y0 + self.camera.height, x0 : x0 + self.camera.width]
        return np.ascontiguousarray(array)

    def image(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 RGB native image -> float32 RGB in [0, 1]."""
        shrinking = self._resized is not None and self._resized[0] < self.native.width
        out = self._apply(rgb, cv2.INTER_LINEAR, cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
        return from_pixels(out)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """Depth in metres; nearest-neighbour so depth edges and invalid zeros never blend."""
        return self._apply(depth, cv2.INTER_NEAREST, cv2.INTER_NEAREST_EXACT)


class Dataset:
    """Frames of one sequence, loaded lazily on ``ds[i]`` (a 3000-frame sequence never sits in memory).

    Readers subclass it, find the frames, camera and GT, and implement ``_read_image`` (uint8 RGB of
    the native camera's size) and ``_read_depth`` (metres) for a source index."""

    kind = "base"
    gt_mesh: Path | None = None
    """The scene's GT mesh file where the dataset ships one (mesh metrics)."""

    def __init__(
        self,
        path: Path,
        camera: Camera,
        timestamps: np.ndarray,
        poses: list[np.ndarray | None],
        depth_available: np.ndarray,
        distortion: Distortion | None = None,
        size=None,
        frames: str | None = None,
        name: str | None = None,
    ):
        self.path = Path(path)
        self.name = name or self.path.name
        self.native_camera = camera
        self.distortion = distortion
        self._source = parse_frame_range(frames, len(timestamps), self.path)
        self._target_size = check_size(size)
        self._preprocess = Preprocessor(camera, distortion, self._target_size)
        self.camera = self._preprocess.camera
        self.timestamps = np.asarray(timestamps, dtype=np.float64)[self._source]
        self._poses = [poses[i] for i in self._source]
        self._depth_available = np.asarray(depth_available, dtype=bool)[self._source]

    def __len__(self) -> int:
        return len(self._source)

    def with_native_camera(self, camera: Camera) -> Dataset:
        """This dataset seen through another native camera (an estimate replacing the guess of
        ``data.intrinsics: auto``); the frames, GT and selection are shared."""
        other = copy.copy(self)
        other.native_camera = camera
        other._preprocess = Preprocessor(camera, self.distortion, self._target_size)
        other.camera = other._preprocess.camera
        return other

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} out of range for {len(self)} frames")
        index %= len(self)
        source = int(self._source[index])
        rgb = self._read_image(source)
        expected = (self.native_camera.height, self.native_camera.width)
        if rgb.shape[:2] != expected:
            raise DatasetError(
                f"{self.path} frame {source}: image is {rgb.shape[1]}x{rgb.shape[0]}, "
                f"expected {expected[1]}x{expected[0]} (the camera's size)"
            )
        depth = self._preprocess.depth(self._read_depth(source)) if self._depth_available[index] else None
        pose = self._poses[index]
        return Frame(index, float(self.timestamps[index]), self._preprocess.image(rgb), depth,
                     None if pose is None else pose.copy())

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def frames_with_gt_pose(self) -> int:
        return sum(pose is not None for pose in self._poses)

    @property
    def frames_with_gt_depth(self) -> int:
        return int(self._depth_available.sum())

    @property
    def has_gt_pose(self) -> bool:
        return self.frames_with_gt_pose > 0

    @property
    def has_gt_depth(self) -> bool:
        return self.frames_with_gt_depth > 0

    def gt_poses(self) -> np.ndarray | None:
        """GT ``T_wc`` ``(N, 4, 4)`` of the selected frames (NaN where a frame has none), None if no GT."""
        if not self.has_gt_pose:
            return None
        return np.stack([np.full((4, 4), np.nan) if pose is None else pose for pose in self._poses])

    def _read_image(self, source: int) -> np.ndarray:
        raise NotImplementedError

    def _read_depth(self, source: int) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        c = self.camera
        return f"{type(self).__name__}({self.name!r}, {len(self)} frames, {c.width}x{c.height})"


class WrappedDataset:
    """A dataset that changes the frames of the one it wraps (`self._dataset`, set by the subclass; its
    `__getitem__` says how) and is that one in everything else: length, camera, timestamps, GT."""

    def __getattr__(self, name):
        if name.startswith("_"):    # private names (and copy/pickle probes before __init__) are not delegated
            raise AttributeError(name)
        return getattr(self._dataset, name)

    def __len__(self) -> int:
        return len(self._dataset)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def read_ahead(dataset, indices):
    """The frames `dataset[i]` of `indices` in order, each next one read on a background thread while the
    caller works on the current one (reading, undistorting and rectifying a frame releases the GIL, so it
    overlaps a render or a metric). One frame ahead: memory stays one frame."""
    indices = list(indices)
    if not indices:
        return
    with ThreadPoolExecutor(1) as pool:
        pending = pool.submit(dataset.__getitem__, indices[0])
        for following in indices[1:]:
            frame = pending.result()
            pending = pool.submit(dataset.__getitem__, following)
            yield frame
        yield pending.result()


@dataclass(frozen=True)
class Calibration:
    """A camera and its distortion from ``data.camera_file``, which a dataset takes in place of its own calibration;
    ``source`` names the file and entry it came from (``cameras.txt:4``, ``camchain.yaml: cam0.resolution``)."""

    camera: Camera
    distortion: Distortion | None
    source: str


def resolve_camera(
    source: Path,
    width: int,
    height: int,
    default: tuple[Camera, Distortion | None] | None,
    intrinsics=None,
    distortion=None,
) -> tuple[Camera, Distortion | None]:
    """The native camera: ``data.intrinsics`` / ``data.distortion`` override ``default`` (a reader's
    file or table; a ``Calibration`` from ``data.camera_file`` in ``intrinsics`` replaces it). ``data.intrinsics:
    auto``, or neither given: a guess the run estimates (no distortion unless ``data.distortion`` gives it)."""
    if isinstance(intrinsics, Calibration):
        source, default, intrinsics = intrinsics.source, (intrinsics.camera, intrinsics.distortion), None
    if intrinsics is not None:
        camera = check_intrinsics(intrinsics, width, height)
        coefficients = check_distortion(distortion)
    elif default is not None:
        camera, coefficients = default
        if (camera.width, camera.height) != (width, height):
            raise DatasetError(
                f"{source}: camera is {camera.width}x{camera.height} but images are {width}x{height}"
            )
        if distortion is not None:
            coefficients = check_distortion(distortion)
    else:
        LOG.info("%s: no intrinsics given (data.intrinsics, camera.yaml): the run estimates the focal length",
                 source)
        camera, coefficients = guessed_camera(width, height), check_distortion(distortion)
    return camera, coefficients


class FileDataset(Dataset):
    """A dataset whose frames are one colour file and one 16-bit depth PNG each (TUM, Replica,
    ScanNet): readers fill `_rgb_paths`, `_depth_paths` (None where a frame has no depth) and
    `_depth_scale` before calling `Dataset.__init__`."""

    _rgb_paths: list[Path]
    _depth_paths: list[Path | None]
    _depth_scale: float

    def _read_image(self, source: int) -> np.ndarray:
        return read_rgb(self._rgb_paths[source])

    def _read_depth(self, source: int) -> np.ndarray:
        return read_depth_png(self._depth_paths[source], self._depth_scale)
