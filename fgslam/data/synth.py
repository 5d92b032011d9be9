"""A procedural textured room rendered on the CPU: the scene with exact GT (poses, depth, mesh) that
tests, the demo and benchmarks run on before any real data.

The room (walls, floor, ceiling, furniture-like boxes, posters and rounded objects) is a small set of
open3d triangle meshes; open3d's raycaster gives, per pixel, the hit surface and its z-depth. Colour
is a *solid* procedural texture evaluated at the 3D hit point (value-noise fBm, tiles, bricks,
stripes, checkers at several scales) times Lambertian shading, so it depends on the surface point
only, never on the view: frames are photometrically consistent, as optical flow assumes. Each
texture band is faded out where it would alias (frequency above half a cycle per pixel, from the
pixel footprint at the hit), which is what mip-mapping does for image textures. Written by hand
because no library renders textured meshes headless on CPU without an OpenGL context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import yaml
from tqdm import tqdm

from fgslam.data.trajectory import write_tum_trajectory
from fgslam.errors import UsageError
from fgslam.runtime.files import write_text

FPS = 30.0
DEPTH_SCALE = 5000.0
ROOM = (6.0, 5.0, 2.7)  # x, y extent centred on the origin, height (world z up, floor at z = 0)
LIGHT_DIRECTION = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])
LAMP_POSITION = np.array([0.5, 0.8, 2.5])


LATTICE = 64  # noise lattice period in cells: far beyond what one view shows at any texture scale
OCTAVE_SHIFT = np.array([17.31, 31.77, 5.13])  # decorrelates noise octaves that share one lattice


# ------------------------------------------------------------------------------------------ textures


def noise_lattice(seed: int) -> np.ndarray:
    """Random values on a periodic 3D lattice, flattened; value noise gathers from it."""
    return np.random.default_rng(seed).random(LATTICE**3, dtype=np.float32)


def _value_noise(points: np.ndarray, lattice: np.ndarray) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] with one lattice cell per unit (table lookup: a per-point
    integer hash costs several times more in numpy)."""
    cell = np.floor(points)
    f = (points - cell).astype(np.float32)
    u = f * f * (3.0 - 2.0 * f)
    i0 = cell.astype(np.int64) & (LATTICE - 1)
    i1 = (i0 + 1) & (LATTICE - 1)
    x = (i0[:, 0] * LATTICE * LATTICE, i1[:, 0] * LATTICE * LATTICE)
    y = (i0[:, 1] * LATTICE, i1[:, 1] * LATTICE)
    z = (i0[:, 2], i1[:, 2])

    def along_z(a, b):
        return lattice[x[a] + y[b] + z[0]] * (1 - u[:, 2]) + lattice[x[a] + y[b] + z[1]] * u[:, 2]
    along_y = [along_z(a, 0) * (1 - u[:, 1]) + along_z(a, 1) * u[:, 1] for a in (0, 1)]
    return along_y[0] * (1 - u[:, 0]) + along_y[1] * u[:, 0]


def _band(frequency: float, footprint: np.ndarray) -> np.ndarray:
    """Weight of a texture band of ``frequency`` cycles/m: 1 below a quarter cycle per pixel, 0 from
    half a cycle (Nyquist) on, so no band aliases."""
    return np.clip((0.5 - frequency * footprint) / 0.25, 0.0, 1.0)


def _fbm(points: np.ndarray, frequency: float, footprint: np.ndarray, lattice: np.ndarray,
         octaves: int = 5) -> np.ndarray:
    """Fractal noise (octaves doubling in frequency, amplitude 0.6x each), zero-mean, about [-0.5, 0.5]."""
    total, norm, amplitude = np.zeros(len(points)), 0.0, 1.0
    for octave in range(octaves):
        f = frequency * 2.0**octave
        weight = _band(f, footprint)
        if np.any(weight > 0):
            noise = _value_noise(points * f + octave * OCTAVE_SHIFT, lattice)
            total = total + amplitude * weight * (noise - 0.5)
        norm += amplitude
        amplitude *= 0.6
    return total * (2.0 / norm) * 1.3


def _soft_step(distance: np.ndarray, width: float, footprint: np.ndarray) -> np.ndarray:
    """1 where ``distance < width``, 0 beyond, with a one-footprint-wide ramp (anti-aliased edge)."""
    return np.clip((width - distance) / np.maximum(footprint, 1e-6) + 0.5, 0.0, 1.0)


def _planar_coordinates(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2D surface coordinates: the two world axes the surface is most aligned with."""
    axis = np.argmax(np.abs(normals), axis=1)
    u = np.where(axis == 0, points[:, 1], points[:, 0])
    v = np.where(axis == 2, points[:, 1], points[:, 2])
    return u, v


@dataclass(frozen=True)
class Material:
    """A procedural texture: ``pattern`` at cell size ``scale`` (m), in ``colours`` (base, alternate,
    accent), reading the scene's noise ``lattice`` at its own ``offset``."""

    pattern: str
    colours: np.ndarray
    scale: float
    lattice: np.ndarray
    offset: np.ndarray

    def albedo(self, points: np.ndarray, normals: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """RGB albedo in [0, 1] at surface points ``(M, 3)``."""
        base, alternate, accent = self.colours
        points = points + self.offset
        detail = _fbm(points, 2.0 / self.scale, footprint, self.lattice)
        u, v = _planar_coordinates(points, normals)
        if self.pattern in ("tiles", "bricks"):
            row = np.floor(v / self.scale)
            shift = 0.5 * (row % 2) if self.pattern == "bricks" else 0.0
            width = 2.0 * self.scale if self.pattern == "bricks" else self.scale
            column = np.floor(u / width + shift)
            fu = (u / width + shift) - column
            fv = v / self.scale - row
            border = np.minimum(np.minimum(fu, 1 - fu) * width, np.minimum(fv, 1 - fv) * self.scale)
            mix = _value_noise(np.stack([column, row, np.zeros_like(row)], axis=1), self.lattice)  # per cell
            mix = 0.5 + (mix - 0.5) * _band(1.0 / self.scale, footprint)
            colour = base + (alternate - base) * mix[:, None]
            colour = colour + (0.35 * detail)[:, None]
            grout = _soft_step(border, 0.04 * self.scale, footprint)[:, None]
            return np.clip(colour * (1 - grout) + accent * grout, 0, 1)
        if self.pattern == "stripes":
            warp = _fbm(points, 0.7 / self.scale, footprint, self.lattice, octaves=3)
            phase = np.sin(2 * np.pi * (u / self.scale + 1.2 * warp))
            t = 0.5 + 0.5 * phase * _band(1.0 / self.scale, footprint)
            colour = base + (alternate - base) * t[:, None] + (0.3 * detail)[:, None]
            return np.clip(colour, 0, 1)
        if self.pattern == "checker":
            s = np.prod(np.sin(np.pi * points / self.scale), axis=1)
            t = 0.5 + 0.5 * np.tanh(4 * s) * _band(0.5 / self.scale, footprint)
            colour = base + (alternate - base) * t[:, None] + (0.3 * detail)[:, None]
            return np.clip(colour, 0, 1)
        # "noise": marbled two-colour fBm with accent speckles.
        t = np.clip(0.5 + 1.6 * detail, 0, 1)
        speckle = _value_noise(points * (8.0 / self.scale), self.lattice)
        spots = np.clip((speckle - 0.72) * 8.0, 0, 1) * _band(8.0 / self.scale, footprint)
        colour = base + (alternate - base) * t[:, None]
        return np.clip(colour * (1 - spots[:, None]) + accent * spots[:, None], 0, 1)


# ------------------------------------------------------------------------------------------------ scene


def box(lo, hi) -> o3d.geometry.TriangleMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mesh = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
    return mesh.translate(lo)


def random_material(rng: np.random.Generator, lattice: np.ndarray, pattern: str, scale: float) -> Material:
    """Random high-contrast palette: base and alternate far apart in brightness, a dark/bright accent."""
    hue = rng.uniform(0, 1)
    light = np.array([0.5 + 0.4 * math.cos(2 * math.pi * (hue + k / 3)) for k in range(3)])
    dark = light[::-1] * rng.uniform(0.15, 0.45)
    accent = np.full(3, 0.05) if rng.uniform() < 0.5 else np.full(3, 0.92)
    colours = np.stack([np.clip(light, 0.1, 0.95), dark, accent])
    return Material(pattern, colours, scale, lattice, rng.uniform(0, LATTICE, size=3))


def build_scene(seed: int) -> list[tuple[o3d.geometry.TriangleMesh, Material]]:
    """Room, furniture and objects with their materials; ``seed`` jitters the layout and textures."""
    rng = np.random.default_rng(seed)

    def jitter(size: float) -> float:
        return rng.uniform(-size, size)

    X, Y, Z = ROOM[0] / 2, ROOM[1] / 2, ROOM[2]
    parts: list[tuple[o3d.geometry.TriangleMesh, str, float]] = []

    room = box((-X, -Y, 0.0), (X, Y, Z))
    room.triangles = o3d.utility.Vector3iVector(np.asarray(room.triangles)[:, ::-1].copy())  # face inwards
    for name, keep in (("floor", lambda c: c[:, 2] < 1e-6), ("ceiling", lambda c: c[:, 2] > Z - 1e-6), ("walls", None)):
        centres = np.asarray(room.vertices)[np.asarray(room.triangles)].mean(axis=1)
        mask = keep(centres) if keep else (centres[:, 2] > 1e-6) & (centres[:, 2] < Z - 1e-6)
        piece = o3d.geometry.TriangleMesh(room.vertices, o3d.utility.Vector3iVector(np.asarray(room.triangles)[mask]))
        pattern, scale = {"floor": ("tiles", 0.45), "ceiling": ("noise", 0.9), "walls": ("bricks", 0.22)}[name]
        parts.append((piece.remove_unreferenced_vertices(), pattern, scale))

    # Table in front of the far (+y) wall, with legs and objects on it.
    tx, ty, top = 0.2 + jitter(0.15), 1.55 + jitter(0.1), 0.75
    parts.append((box((tx - 0.7, ty - 0.4, top - 0.05), (tx + 0.7, ty + 0.4, top)), "stripes", 0.06))
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = tx + sx * 0.62, ty + sy * 0.32
            parts.append((box((x - 0.03, y - 0.03, 0.0), (x + 0.03, y + 0.03, top - 0.05)), "stripes", 0.05))
    sphere = o3d.geometry.TriangleMesh.create_sphere(0.14, resolution=24).translate((tx - 0.35, ty, top + 0.14))
    vase = o3d.geometry.TriangleMesh.create_cylinder(0.08, 0.35, resolution=32, split=4).translate(
        (tx + 0.3, ty + 0.1, top + 0.175))
    torus = o3d.geometry.TriangleMesh.create_torus(0.12, 0.04, 32, 16).translate((tx + 0.05, ty - 0.18, top + 0.04))
    parts += [(sphere, "checker", 0.05), (vase, "noise", 0.08), (torus, "checker", 0.04)]
    parts.append((box((tx - 0.1, ty + 0.05, top), (tx + 0.12, ty + 0.3, top + 0.18)), "noise", 0.06))

    # Shelves against the far wall, with boxes on the boards.
    sx0 = -1.9 + jitter(0.15)
    parts.append((box((sx0, Y - 0.4, 0.0), (sx0 + 0.05, Y, 1.9)), "stripes", 0.07))
    parts.append((box((sx0 + 1.1, Y - 0.4, 0.0), (sx0 + 1.15, Y, 1.9)), "stripes", 0.07))
    for level in (0.05, 0.5, 0.95, 1.4, 1.85):
        parts.append((box((sx0, Y - 0.4, level), (sx0 + 1.15, Y, level + 0.04)), "stripes", 0.07))
        for k in range(2):
            x = sx0 + 0.12 + k * 0.5 + rng.uniform(0, 0.2)
            h = rng.uniform(0.15, 0.35)
            parts.append((box((x, Y - 0.32, level + 0.04), (x + 0.25, Y - 0.05, level + 0.04 + h)), "noise", 0.05))

    # Cabinet and sofa on the side walls, a rug, posters on every wall.
    parts.append((box((X - 0.5, 0.6 + jitter(0.2), 0.0), (X, 1.8, 1.1)), "checker", 0.12))
    parts.append((box((-X, -0.2 + jitter(0.2), 0.0), (-X + 0.8, 1.6, 0.45)), "noise", 0.12))
    parts.append((box((-X, -0.2, 0.45), (-X + 0.25, 1.6, 0.95)), "noise", 0.12))
    parts.append((box((-1.2, 0.7, 0.0), (1.3, 2.0, 0.012)), "stripes", 0.15))
    posters = [
        ((-0.6, Y - 0.02, 1.2), (0.6, Y, 2.1)),
        ((1.3, Y - 0.02, 1.0), (2.3, Y, 1.8)),
        ((X - 0.02, -1.0, 1.3), (X, 0.3, 2.2)),
        ((-X, -1.8, 1.2), (-X + 0.02, -0.6, 2.0)),
        ((-0.8, -Y, 1.0), (0.8, -Y + 0.02, 2.0)),
    ]
    for lo, hi in posters:
        parts.append((box(lo, hi), ["noise", "checker", "stripes"][int(rng.integers(3))], rng.uniform(0.06, 0.2)))
    cone = o3d.geometry.TriangleMesh.create_cone(0.25, 0.7, resolution=32, split=4).translate(
        (2.0, -1.6 + jitter(0.2), 0.0))
    ball = o3d.geometry.TriangleMesh.create_sphere(0.3, resolution=24).translate((-2.0, -1.5 + jitter(0.2), 0.3))
    parts += [(cone, "checker", 0.08), (ball, "noise", 0.1)]

    lattice = noise_lattice(seed)
    return [(mesh, random_material(rng, lattice, pattern, scale)) for mesh, pattern, scale in parts]


# ------------------------------------------------------------------------------------------ trajectory


def camera_path(frames: int, loop: bool = False, laps: int | None = None) -> np.ndarray:
    """Smooth camera poses ``T_wc`` (N, 4, 4) on an ellipse of 1.8 x 1.2 m at eye height, turning
    +-40 degrees in yaw with some pitch and roll. ``loop`` runs the full ellipse back to the exact start
    pose (the start view is revisited); otherwise half of it (1.2 m apart, 2.4 m travelled). ``laps``
    runs the full ellipse that many times in ``frames`` frames (long sequences that keep revisiting
    the room, so loops keep being found)."""
    if laps is not None and laps < 1:
        raise UsageError(f"--laps {laps}: need at least 1 lap")
    turns = laps if laps is not None else (1.0 if loop else 0.5)
    s = np.linspace(0.0, 2.0 * np.pi * turns, frames)
    position = np.stack([0.9 * np.sin(s), -0.6 + 0.6 * (1 - np.cos(s)), 1.35 + 0.1 * np.sin(2 * s)], axis=1)
    yaw = np.radians(90.0 + 40.0 * np.sin(s))
    pitch = np.radians(-12.0 + 6.0 * np.sin(2 * s))
    roll = np.radians(4.0 * np.sin(3 * s))
    forward = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(forward, right)
    c, r = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = c * right + r * down, c * down - r * right
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = np.stack([right, down, forward], axis=2)
    poses[:, :3, 3] = position
    return poses


# ------------------------------------------------------------------------------------------- rendering


class Renderer:
    """Raycasts the scene for a pinhole camera; ``render(T_wc)`` -> (uint8 RGB, float32 z-depth)."""

    def __init__(self, scene: list[tuple[o3d.geometry.TriangleMesh, Material]], intrinsics, width: int, height: int):
        self._raycaster = o3d.t.geometry.RaycastingScene()
        self._materials = []
        for mesh, material in scene:
            self._raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            self._materials.append(material)
        fx, fy, cx, cy = intrinsics
        self._focal = 0.5 * (fx + fy)
        v, u = np.mgrid[0:height, 0:width].astype(np.float64)
        # Camera-frame rays with z = 1, so the raycaster's ray parameter is the z-depth.
        self._rays_c = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        self._shape = (height, width)

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # einsum, not @: BLAS threads spin for a 3x3 product and cost 10x under CPU contention.
        directions = np.einsum("nj,ij->ni", self._rays_c, T_wc[:3, :3])
        origins = np.broadcast_to(T_wc[:3, 3], directions.shape)
        rays = o3d.core.Tensor(np.concatenate([origins, directions], axis=1).astype(np.float32))
        hits = self._raycaster.cast_rays(rays)
        depth = hits["t_hit"].numpy().astype(np.float64)
        geometry = hits["geometry_ids"].numpy().astype(np.int64)
        normals = hits["primitive_normals"].numpy().astype(np.float64)
        valid = np.isfinite(depth)
        rgb = np.zeros((len(depth), 3))
        points = T_wc[:3, 3] + directions * np.where(valid, depth, 0.0)[:, None]
        unit = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        facing = np.sum(normals * unit, axis=1)
        normals = np.where((facing > 0)[:, None], -normals, normals)  # two-sided: face the camera
        footprint = depth / self._focal / np.maximum(np.abs(facing), 0.25)
        hit = np.flatnonzero(valid)
        order = hit[np.argsort(geometry[hit], kind="stable")]
        starts = np.searchsorted(geometry[order], np.arange(len(self._materials) + 1))
        for index, material in enumerate(self._materials):
            pixels = order[starts[index] : starts[index + 1]]
            if len(pixels):
                rgb[pixels] = material.albedo(points[pixels], normals[pixels], footprint[pixels])
        to_lamp = LAMP_POSITION - points
        lamp_distance = np.linalg.norm(to_lamp, axis=1)
        lamp = np.clip(np.sum(normals * to_lamp, axis=1) / np.maximum(lamp_distance, 1e-6), 0, None)
        sun = np.clip(np.einsum("nj,j->n", normals, LIGHT_DIRECTION), 0, None)
        shading = 0.35 + 0.35 * sun + 0.7 * lamp / (1.0 + 0.12 * lamp_distance**2)
        rgb = np.clip(rgb * shading[:, None], 0.0, 1.0)
        rgb[~valid] = 0.0
        image = np.round(rgb * 255.0).astype(np.uint8).reshape(*self._shape, 3)
        return image, np.where(valid, depth, 0.0).astype(np.float32).reshape(self._shape)


def scene_mesh(scene: list[tuple[o3d.geometry.TriangleMesh, Material]]) -> o3d.geometry.TriangleMesh:
    """All parts in one mesh, each vertex-coloured with its material's mean colour (for viewers)."""
    combined = o3d.geometry.TriangleMesh()
    for mesh, material in scene:
        part = o3d.geometry.TriangleMesh(mesh)
        part.paint_uniform_color(0.5 * (material.colours[0] + material.colours[1]))
        combined += part
    combined.compute_vertex_normals()
    return combined


DEFAULT_FOCAL = 0.8125    # focal length / image width: a 63-degree horizontal field of view


def default_intrinsics(width: int, height: int, focal: float = DEFAULT_FOCAL) -> tuple[float, float, float, float]:
    """Focal length `focal` x the width, principal point at the image centre."""
    if focal <= 0:
        raise UsageError(f"--focal {focal}: the focal length as a fraction of the width must be > 0")
    return focal * width, focal * width, (width - 1) / 2.0, (height - 1) / 2.0


def generate(out_dir, frames: int = 120, size=(320, 240), loop: bool = False, seed: int = 0,
             laps: int | None = None, progress: bool = False, focal: float = DEFAULT_FOCAL) -> Path:
    """Render the room along `camera_path` into ``out_dir`` (`write_sequence`); ``laps`` as in `camera_path`."""
    return write_sequence(out_dir, build_scene(seed), camera_path(frames, loop, laps), size, progress, focal)


def write_sequence(out_dir, scene: list[tuple[o3d.geometry.TriangleMesh, Material]], poses: np.ndarray,
                   size=(320, 240), progress: bool = False, focal: float = DEFAULT_FOCAL) -> Path:
    """Render ``scene`` from ``poses`` into ``out_dir`` in the TUM layout (``rgb/``, ``depth/`` scale 5000,
    ``rgb.txt``, ``depth.txt``, ``groundtruth.txt``) plus ``camera.yaml`` and ``mesh.ply``; ``focal`` is the
    focal length as a fraction of the width (another camera: a run told ``data.intrinsics=auto`` must find it)."""
    frames = len(poses)
    if frames < 2:
        raise UsageError(f"--frames {frames}: need at least 2 frames")
    width, height = (int(v) for v in size)
    if width < 8 or height < 8:
        raise UsageError(f"--size {size!r}: need at least 8x8 pixels")
    out = Path(out_dir)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    intrinsics = default_intrinsics(width, height, focal)
    renderer = Renderer(scene, intrinsics, width, height)
    timestamps = np.arange(frames) / FPS
    rgb_lines, depth_lines = ["# color images\n# timestamp filename\n"], ["# depth maps\n# timestamp filename\n"]
    for t, T_wc in tqdm(list(zip(timestamps, poses)), unit="frame", desc="synth", disable=not progress):
        image, depth = renderer.render(T_wc)
        name = f"{t:.6f}.png"
        cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / "depth" / name), np.clip(np.round(depth * DEPTH_SCALE), 0, 65535).astype(np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{name}\n")
        depth_lines.append(f"{t:.6f} depth/{name}\n")
    write_text(out / "rgb.txt", "".join(rgb_lines))
    write_text(out / "depth.txt", "".join(depth_lines))
    write_tum_trajectory(out / "groundtruth.txt", timestamps, poses)
    fx, fy, cx, cy = intrinsics
    camera = dict(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)
    write_text(out / "camera.yaml", yaml.safe_dump(camera, sort_keys=False))
    o3d.io.write_triangle_mesh(str(out / "mesh.ply"), scene_mesh(scene), write_ascii=False)
    return out
