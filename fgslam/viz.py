"""Rerun logging of a SLAM session (config `viz.rerun: off|save|spawn|connect ADDR`) and `fgslam view`.

Entity paths (the `frame` timeline is the input frame index):
  world/trajectory/estimate, world/trajectory/gt   line strips (GT Sim(3)-aligned to the estimate)
  world/camera (+ /image)                          current camera frustum and downsampled image
  world/map                                        Gaussian centres as coloured points (downsampled)
  world/graph/edges, world/graph/loops             keyframe graph edges between camera centres
  keyframes/{image,mono,mv_depth,proxy_depth,count,w_mv}   per-keyframe maps
  timings/<stage>                                  seconds per stage (scalars)
Images are downsampled by `viz.image_stride`, the map to at most `viz.max_points` points, so the
logging cost stays bounded; rerun's SDK batches and writes from its own thread. With `off` no
logger exists and nothing is paid.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from fgslam.rundir import RunDir

ENTITY_PATHS = ("world/trajectory/estimate", "world/camera", "world/camera/image", "world/map",
                "world/graph/edges", "keyframes/image", "keyframes/proxy_depth", "keyframes/count",
                "keyframes/w_mv", "keyframes/mv_depth")


class RerunLogger:
    def __init__(self, mode: str, run_dir: Path, intrinsics, size: tuple[int, int], image_stride: int = 2,
                 max_points: int = 20000):
        import rerun as rr

        self.rr, self.stride, self.max_points = rr, max(1, image_stride), max_points
        self.intrinsics, self.size = tuple(float(v) for v in intrinsics), size
        self.rec = rr.RecordingStream("fgslam", recording_id=run_dir.name)
        if mode == "save":
            self.path = RunDir(run_dir).recording
            self.tmp = self.path.with_name(f".{self.path.name}.partial")
            self.rec.save(str(self.tmp))
        elif mode == "spawn":
            self.path = self.tmp = None
            self.rec.spawn()
        elif mode.startswith("connect"):
            address = mode.split(maxsplit=1)[1] if " " in mode else "rerun+http://127.0.0.1:9876/proxy"
            self.path = self.tmp = None
            self.rec.connect_grpc(address)
        else:
            raise ValueError(f"viz.rerun must be off, save, spawn or 'connect ADDR', got {mode!r}")
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)

    def _time(self, frame: int) -> None:
        self.rec.set_time("frame", sequence=int(frame))

    def _small(self, image: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(image[:: self.stride, :: self.stride])

    def frame(self, index: int, T_wc: np.ndarray, image: np.ndarray) -> None:
        rr = self.rr
        self._time(index)
        fx, fy, cx, cy = self.intrinsics
        s = self.stride
        self.rec.log("world/camera", rr.Transform3D(translation=T_wc[:3, 3], mat3x3=T_wc[:3, :3]))
        self.rec.log("world/camera/image", rr.Pinhole(focal_length=[fx / s, fy / s], principal_point=[cx / s, cy / s],
                                                      resolution=[self.size[0] // s, self.size[1] // s]))
        self.rec.log("world/camera/image", rr.Image((np.clip(self._small(image), 0, 1) * 255).astype(np.uint8)))

    def trajectory(self, index: int, positions: np.ndarray, gt_positions: np.ndarray | None = None) -> None:
        rr = self.rr
        self._time(index)
        self.rec.log("world/trajectory/estimate", rr.LineStrips3D([positions], colors=[[230, 60, 40]]))
        if gt_positions is not None:
            self.rec.log("world/trajectory/gt", rr.LineStrips3D([gt_positions], colors=[[40, 40, 40]]))

    def keyframe(self, index: int, image: np.ndarray, fused, mono_depth: np.ndarray | None = None) -> None:
        rr = self.rr
        self._time(index)
        self.rec.log("keyframes/image", rr.Image((np.clip(self._small(image), 0, 1) * 255).astype(np.uint8)))
        self.rec.log("keyframes/mv_depth", rr.DepthImage(self._small(fused.mv_depth)))
        self.rec.log("keyframes/proxy_depth", rr.DepthImage(self._small(fused.depth)))
        self.rec.log("keyframes/count", rr.Image(self._small(fused.count).astype(np.uint8)))
        self.rec.log("keyframes/w_mv", rr.Image(self._small(fused.w_mv).astype(np.float32)))
        if mono_depth is not None:
            self.rec.log("keyframes/mono", rr.DepthImage(self._small(mono_depth).astype(np.float32)))

    def map(self, index: int, means: np.ndarray, colors: np.ndarray) -> None:
        self._time(index)
        if len(means) > self.max_points:
            pick = np.random.default_rng(0).choice(len(means), self.max_points, replace=False)
            means, colors = means[pick], colors[pick]
        self.rec.log("world/map", self.rr.Points3D(means, colors=np.clip(colors, 0, 1)))

    def graph(self, index: int, centres: np.ndarray, edges, loops=()) -> None:
        rr = self.rr
        self._time(index)
        if len(edges):
            self.rec.log("world/graph/edges", rr.LineStrips3D([[centres[i], centres[j]] for i, j in edges],
                                                              colors=[[90, 140, 220]]))
        if len(loops):
            self.rec.log("world/graph/loops", rr.LineStrips3D([[centres[i], centres[j]] for i, j in loops],
                                                              colors=[[40, 200, 80]]))

    def timings(self, index: int, seconds: dict[str, float]) -> None:
        self._time(index)
        for stage, value in seconds.items():
            self.rec.log(f"timings/{stage}", self.rr.Scalars(float(value)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        if self.path is not None and self.tmp.exists():
            self.tmp.replace(self.path)


def make_logger(cfg: dict, run_dir: Path, camera) -> RerunLogger | None:
    mode = cfg["viz"]["rerun"]
    if mode == "off":
        return None
    return RerunLogger(mode, run_dir, camera.intrinsics, (camera.width, camera.height),
                       cfg["viz"]["image_stride"], cfg["viz"]["max_points"])


def entity_row_counts(path: Path) -> dict[str, int]:
    """Rows logged per entity path in a recording (read back with rerun's own RRD reader)."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            path = chunk.entity_path.lstrip("/")
            counts[path] = counts.get(path, 0) + chunk.num_rows
    return counts


def view(run_dir: Path) -> None:
    """Open the run's recording in the rerun viewer, or say how to open it elsewhere."""
    import os
    import subprocess

    recording = RunDir(run_dir).recording
    if not recording.exists():
        raise FileNotFoundError(f"{recording}: no recording (was the run made with viz.rerun=off?)")
    viewer = shutil.which("rerun")
    if viewer and (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        subprocess.run([viewer, str(recording)], check=False)
    else:
        print(f"no display here; open it on a machine with one:\n  rerun {recording.resolve()}")
