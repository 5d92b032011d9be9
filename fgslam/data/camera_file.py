"""Calibrations other tools write, for ``data.camera_file``: COLMAP's ``cameras.txt`` (one camera) and Kalibr's
camchain YAML (``cam0``), or a ``camera.yaml``. EuRoC's ``sensor.yaml`` describes its camera in Kalibr's terms and
is read by the same ``kalibr_camera``. The text format is read here: pycolmap is an optional extra, and it reads
only whole models (cameras, images and points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from fgslam.data.base import (
    CORNER_PIXEL_CENTRE,
    Calibration,
    Camera,
    Distortion,
    check_distortion,
    check_model,
    read_camera_yaml,
)
from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import read_lines

COLMAP_ROW = "CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"
COLMAP_MODELS = {
    # name: (its parameters, -> ((fx, fy, cx, cy), lens model, coefficients in OpenCV's order))
    "SIMPLE_PINHOLE": ("f cx cy", lambda f, cx, cy: ((f, f, cx, cy), "pinhole", None)),
    "PINHOLE": ("fx fy cx cy", lambda fx, fy, cx, cy: ((fx, fy, cx, cy), "pinhole", None)),
    "SIMPLE_RADIAL": ("f cx cy k", lambda f, cx, cy, k: ((f, f, cx, cy), "pinhole", [k, 0, 0, 0])),
    "RADIAL": ("f cx cy k1 k2", lambda f, cx, cy, k1, k2: ((f, f, cx, cy), "pinhole", [k1, k2, 0, 0])),
    "OPENCV": ("fx fy cx cy k1 k2 p1 p2", lambda fx, fy, cx, cy, *k: ((fx, fy, cx, cy), "pinhole", k)),
    "OPENCV_FISHEYE": ("fx fy cx cy k1 k2 k3 k4", lambda fx, fy, cx, cy, *k: ((fx, fy, cx, cy), "fisheye", k)),
}

KALIBR_DISTORTIONS = {"radtan": "pinhole", "radial-tangential": "pinhole", "plumb_bob": "pinhole",
                      "equidistant": "fisheye", "none": None}
"""Kalibr's distortion models (and the names EuRoC's sensor.yaml uses) as lens models: radtan k1 k2 r1 r2 is
OpenCV's k1 k2 p1 p2, equidistant k1 .. k4 is cv2.fisheye's."""


def yaml_numbers(value, count: int, where: str) -> list[float]:
    """``count`` finite numbers of a YAML list; ``where`` names the file and field."""
    try:
        values = [float(v) for v in value]
        if len(values) != count or not np.all(np.isfinite(values)):
            raise ValueError
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: expected {count} numbers, got {value!r}") from None
    return values


def kalibr_camera(spec: dict, where: str, coefficients_key: str) -> tuple[Camera, Distortion | None]:
    """Camera and distortion of a camera in Kalibr's terms: camera_model pinhole, intrinsics [fu, fv, pu, pv],
    resolution [width, height], distortion_model (``KALIBR_DISTORTIONS``) and its coefficients under
    ``coefficients_key``. ``where`` starts every error (``file: `` or ``file: cam0.``)."""
    if spec.get("camera_model", "pinhole") != "pinhole":
        raise DatasetError(f"{where}camera_model: {spec['camera_model']!r} is not supported (expected pinhole)")
    name = spec.get("distortion_model", "radtan")
    if name not in KALIBR_DISTORTIONS:
        raise DatasetError(f"{where}distortion_model: {name!r} is not supported (expected "
                           f"{' | '.join(KALIBR_DISTORTIONS)})")
    fx, fy, cx, cy = yaml_numbers(spec.get("intrinsics"), 4, f"{where}intrinsics")
    width, height = yaml_numbers(spec.get("resolution"), 2, f"{where}resolution")
    if fx <= 0 or fy <= 0:
        raise DatasetError(f"{where}intrinsics: focal lengths must be positive, got {fx}, {fy}")
    if width <= 0 or height <= 0 or not (width.is_integer() and height.is_integer()):
        raise DatasetError(f"{where}resolution: expected [width, height] in pixels, got {[width, height]}")
    model, coefficients = KALIBR_DISTORTIONS[name], spec.get(coefficients_key)
    distortion = None
    if model is not None:
        key = f"{where}{coefficients_key}"
        distortion = check_distortion(coefficients, key, check_model(model, f"{where}distortion_model", coefficients,
                                                                     key))
    return Camera(fx, fy, cx, cy, int(width), int(height)), distortion


def read_kalibr_camchain(path: Path, spec) -> Calibration:
    """cam0 of a Kalibr camchain (``kalibr_calibrate_cameras`` output)."""
    camera = spec.get("cam0") if isinstance(spec, dict) else None
    if not isinstance(camera, dict):
        raise DatasetError(f"{path}: no cam0 (expected a Kalibr camchain with cam0: intrinsics, distortion_model, "
                           "distortion_coeffs, resolution; or a camera.yaml: fx fy cx cy width height)")
    native, distortion = kalibr_camera(camera, f"{path}: cam0.", "distortion_coeffs")
    return Calibration(native, distortion, f"{path}: cam0.resolution")


def read_colmap_cameras(path: Path) -> Calibration:
    """The camera of a COLMAP cameras.txt (``COLMAP_MODELS``); a file of several cameras is taken when they are one
    camera repeated, and refused otherwise."""
    rows = []
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        if len(fields) >= 2 and fields[1] not in COLMAP_MODELS:
            raise DatasetError(f"{path}:{number}: camera model {fields[1]!r} is not supported (expected "
                               f"{' | '.join(COLMAP_MODELS)})")
        try:
            if len(fields) < 4:
                raise ValueError
            width, height, params = int(fields[2]), int(fields[3]), [float(v) for v in fields[4:]]
            if width <= 0 or height <= 0 or not np.all(np.isfinite(params)):
                raise ValueError
        except ValueError:
            raise DatasetError(f"{path}:{number}: expected '{COLMAP_ROW}' (positive integer size, numbers)") from None
        names = COLMAP_MODELS[fields[1]][0]
        if len(params) != len(names.split()):
            raise DatasetError(f"{path}:{number}: {fields[1]} takes {len(names.split())} parameters ({names}), "
                               f"got {len(params)}")
        rows.append((number, (fields[1], width, height, params)))
    if not rows:
        raise DatasetError(f"{path}: no cameras (expected '{COLMAP_ROW}' rows)")
    number, (name, width, height, params) = rows[0]
    others = [line for line, row in rows if row != rows[0][1]]
    if others:
        raise DatasetError(f"{path}: {len(rows)} cameras that differ (lines {number} and {others[0]}); "
                           "data.camera_file takes the calibration of one camera")
    (fx, fy, cx, cy), model, coefficients = COLMAP_MODELS[name][1](*params)
    if fx <= 0 or fy <= 0:
        raise DatasetError(f"{path}:{number}: focal lengths must be positive, got {fx}, {fy}")
    camera = Camera(fx, fy, cx - CORNER_PIXEL_CENTRE, cy - CORNER_PIXEL_CENTRE, width, height)
    return Calibration(camera, check_distortion(coefficients, f"{path}:{number}", model), f"{path}:{number}")


def read_camera_file(path) -> Calibration:
    """The calibration of ``data.camera_file``: a COLMAP cameras.txt (``.txt``), else YAML: a Kalibr camchain
    (``cam0``) or a camera.yaml (``fx``, ...)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise DatasetError(f"{path}: no such file (data.camera_file: a COLMAP cameras.txt, a Kalibr camchain or a "
                           "camera.yaml)")
    if path.suffix.lower() == ".txt":
        return read_colmap_cameras(path)
    try:
        spec = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise DatasetError(f"{path}: cannot parse camera file ({type(error).__name__})") from None
    if isinstance(spec, dict) and "fx" in spec:
        return Calibration(*read_camera_yaml(path), str(path))
    return read_kalibr_camchain(path, spec)
