"""Forward-motion scenes for `fgslam synth --path corridor | street`: a camera walking down a corridor or
driving along a street, at a given speed per frame, through geometry rendered with the room's materials
and renderer (fgslam/data/synth.py), so the footage users bring most (moving into the scene) has exact GT.

World frame as in the room: z up, the camera travels along +y. The scenes extend past the end of the
path by their far distance, so the last frame still looks into geometry.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.data.synth import DEFAULT_FOCAL, box, noise_lattice, random_material, write_sequence
from fgslam.errors import UsageError

PATHS = ("corridor", "street")
DEFAULT_SPEED = {"corridor": 0.05, "street": 0.5}
"""Metres per frame: a walk at 1.5 m/s and a drive at 15 m/s, both at 30 frames per second."""
EYE_HEIGHT = {"corridor": 1.6, "street": 1.65}        # the street's is KITTI's camera height
FAR = {"corridor": 12.0, "street": 60.0}               # scene beyond the end of the path (m)


def build_corridor(seed: int, length: float) -> list:
    """A 2.4 m wide, 2.7 m high corridor from y = -2 to `length` + FAR, with doors, posters and boxes
    along the walls and an end wall."""
    rng = np.random.default_rng(seed)
    end, half, top = length + FAR["corridor"], 1.2, 2.7
    parts = [(box((-half - 0.1, -2.0, -0.1), (half + 0.1, end, 0.0)), "tiles", 0.45),
             (box((-half - 0.1, -2.0, top), (half + 0.1, end, top + 0.1)), "noise", 0.9),
             (box((-half - 0.1, -2.0, 0.0), (-half, end, top)), "bricks", 0.22),
             (box((half, -2.0, 0.0), (half + 0.1, end, top)), "bricks", 0.22),
             (box((-half, end, 0.0), (half, end + 0.1, top)), "checker", 0.3)]
    y = -1.0
    while y < end - 1.0:
        side = rng.choice([-1.0, 1.0])
        kind = rng.integers(3)
        if kind == 0:       # a door frame set into the wall
            lo, hi = (half - 0.03, y, 0.0), (half, y + 0.9, 2.1)
            pattern, scale = "stripes", 0.08
        elif kind == 1:     # a poster
            lo, hi = (half - 0.02, y, 1.0), (half, y + rng.uniform(0.6, 1.2), 1.9)
            pattern, scale = ["noise", "checker", "stripes"][int(rng.integers(3))], rng.uniform(0.06, 0.2)
        else:               # a box on the floor
            depth = rng.uniform(0.3, 0.5)
            lo, hi = (half - depth, y, 0.0), (half, y + rng.uniform(0.4, 0.8), rng.uniform(0.4, 1.0))
            pattern, scale = "noise", 0.1
        if side < 0:
            lo, hi = (-hi[0], lo[1], lo[2]), (-lo[0], hi[1], hi[2])
        parts.append((box(lo, hi), pattern, scale))
        y += rng.uniform(0.8, 2.0)
    return _with_materials(parts, rng, seed)


def build_street(seed: int, length: float) -> list:
    """An 8 m wide road from y = -10 to `length` + FAR between pavements and buildings of 5-16 m
    (open sky above: no geometry, black, as an unlit sky would be to flow), with parked cars."""
    rng = np.random.default_rng(seed)
    end = length + FAR["street"]
    parts = [(box((-4.0, -10.0, -0.1), (4.0, end, 0.0)), "noise", 0.6),
             (box((-7.0, -10.0, -0.1), (-4.0, end, 0.12)), "tiles", 0.5),
             (box((4.0, -10.0, -0.1), (7.0, end, 0.12)), "tiles", 0.5)]
    for side in (-1.0, 1.0):
        y = -10.0
        while y < end:
            width = rng.uniform(6.0, 14.0)
            x0 = 7.0 + rng.uniform(0.0, 1.0)
            lo, hi = (x0, y, 0.0), (x0 + 8.0, y + width, rng.uniform(5.0, 16.0))
            parts.append((box(*_mirror(lo, hi, side)), ["bricks", "tiles", "stripes"][int(rng.integers(3))],
                          rng.uniform(0.3, 0.8)))
            y += width + rng.uniform(0.0, 3.0)
        y = -5.0 + rng.uniform(0.0, 5.0)
        while y < end:
            lo, hi = (2.4, y, 0.0), (3.9, y + 4.2, 1.45)
            parts.append((box(*_mirror(lo, hi, side)), "checker", rng.uniform(0.15, 0.3)))
            y += 4.2 + rng.uniform(2.0, 12.0)
    return _with_materials(parts, rng, seed)


def _mirror(lo, hi, side: float):
    """The box (lo, hi) on the +x side of the road, or its mirror image on the -x side."""
    if side > 0:
        return lo, hi
    return (-hi[0], lo[1], lo[2]), (-lo[0], hi[1], hi[2])


def _with_materials(parts, rng, seed: int) -> list:
    lattice = noise_lattice(seed)
    return [(mesh, random_material(rng, lattice, pattern, scale)) for mesh, pattern, scale in parts]


def build_forward_scene(path: str, seed: int, length: float) -> list:
    if path not in PATHS:
        raise UsageError(f"--path {path}: expected one of {', '.join(PATHS)}")
    return (build_corridor if path == "corridor" else build_street)(seed, length)


def forward_path(path: str, frames: int, speed: float) -> np.ndarray:
    """Poses `T_wc` (N, 4, 4) moving `speed` m per frame along +y at eye height, with a gentle weave
    (0.15 m sideways, 3 degrees of yaw, 1 degree of pitch; a car's weave is a lane's width over 60 m,
    a walker's over 6 m) so that the motion is not a pure translation."""
    if speed <= 0:
        raise UsageError(f"--speed {speed}: metres per frame must be > 0")
    s = np.arange(frames) * speed
    period = 60.0 if path == "street" else 6.0
    phase = 2.0 * np.pi * s / period
    position = np.stack([0.15 * np.sin(phase), s, EYE_HEIGHT[path] + 0.02 * np.sin(2 * phase)], axis=1)
    yaw = np.radians(90.0 + 3.0 * np.cos(phase))
    pitch = np.radians(1.0 * np.sin(phase))
    forward = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(forward, right)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = np.stack([right, down, forward], axis=2)
    poses[:, :3, 3] = position
    return poses


def generate_forward(out_dir, path: str = "corridor", frames: int = 60, speed: float | None = None, size=(320, 240),
                     seed: int = 0, progress: bool = False, focal: float = DEFAULT_FOCAL) -> Path:
    """Render `path` at `speed` m per frame (default `DEFAULT_SPEED`) into ``out_dir`` (`write_sequence`)."""
    speed = DEFAULT_SPEED[path] if speed is None else float(speed)
    poses = forward_path(path, frames, speed)
    return write_sequence(out_dir, build_forward_scene(path, seed, frames * speed), poses, size, progress, focal)
