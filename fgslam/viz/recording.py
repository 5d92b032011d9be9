"""Rerun logging of a SLAM session (config `viz.rerun: off|save|spawn|connect ADDR`).

Entity paths (the `frame` timeline is the input frame index):
  world/trajectory/estimate, world/trajectory/gt   line strips (GT Sim(3)-aligned to the estimate)
  world/camera (+ /image)                          current camera frustum and downsampled image
  world/map                                        the Gaussians as solid ellipsoids (see `map`)
  world/graph/edges, world/graph/loops             keyframe graph edges between camera centres
  keyframes/{image,mono,mv_depth,proxy_depth,count,w_mv}   per-keyframe maps
  timings/<stage>                                  seconds per stage (scalars)
Images are downsampled by `viz.image_stride`, the map to the `viz.max_points` most opaque Gaussians, so
the logging cost stays bounded; rerun's SDK batches and writes from its own thread. With `off` no
logger exists and nothing is paid. The recording carries its blueprint (`blueprint()`): the viewer opens
on the 3D scene beside the frame and keyframe images, not on rerun's guess of a layout.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.errors import ConfigError
from fgslam.export import MIN_OPACITY
from fgslam.pixels import to_pixels
from fgslam.rundir import RunDir
from fgslam.settings import settings_from
from fgslam.settings.sections import VizSettings

# an ellipsoid's half axes in standard deviations: where a Gaussian's weight falls to exp(-2) = 0.14 of its
# peak, about the extent a splat renderer shows of it
ELLIPSOID_SIGMAS = 2.0


def blueprint():
    """The viewer's layout: the 3D scene (map, trajectories, graph, the camera's frustum with its image)
    beside the current frame, the keyframe maps in tabs and the stage timings."""
    import rerun.blueprint as rrb

    keyframe_maps = [rrb.Spatial2DView(name=name, origin=f"keyframes/{entity}") for name, entity in (
        ("keyframe", "image"), ("proxy depth", "proxy_depth"), ("multi-view depth", "mv_depth"),
        ("mono depth", "mono"), ("views per pixel", "count"), ("multi-view weight", "w_mv"))]
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial3DView(name="map", origin="world"),
        rrb.Vertical(rrb.Spatial2DView(name="frame", origin="world/camera/image"), rrb.Tabs(*keyframe_maps),
                     rrb.TimeSeriesView(name="timings", origin="timings")),
        column_shares=[3, 2]), collapse_panels=True)


def most_opaque(opacities: np.ndarray, cap: int) -> np.ndarray:
    """Indices of the at most `cap` most opaque Gaussians with opacity >= MIN_OPACITY, in map order
    (the nearly transparent ones show nothing and would take the place of ones that do)."""
    visible = np.flatnonzero(opacities >= MIN_OPACITY)
    if len(visible) > cap:
        visible = np.sort(visible[np.argpartition(-opacities[visible], cap - 1)[:cap]])
    return visible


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
            self.rec.save(str(self.tmp), default_blueprint=blueprint())
        elif mode == "spawn":
            self.path = self.tmp = None
            self.rec.spawn(default_blueprint=blueprint())
        elif mode.startswith("connect"):
            address = mode.split(maxsplit=1)[1] if " " in mode else "rerun+http://127.0.0.1:9876/proxy"
            self.path = self.tmp = None
            self.rec.connect_grpc(address, default_blueprint=blueprint())
        else:
            raise ConfigError(f"viz.rerun must be off, save, spawn or 'connect ADDR', got {mode!r}")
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
        self.rec.log("world/camera/image", rr.Image(to_pixels(self._small(image))))

    def trajectory(self, index: int, positions: np.ndarray, gt_positions: np.ndarray | None = None) -> None:
        rr = self.rr
        self._time(index)
        self.rec.log("world/trajectory/estimate", rr.LineStrips3D([positions], colors=[[230, 60, 40]]))
        if gt_positions is not None:
            self.rec.log("world/trajectory/gt", rr.LineStrips3D([gt_positions], colors=[[40, 40, 40]]))

    def keyframe(self, index: int, image: np.ndarray, fused, mono_depth: np.ndarray | None = None) -> None:
        rr = self.rr
        self._time(index)
        self.rec.log("keyframes/image", rr.Image(to_pixels(self._small(image))))
        self.rec.log("keyframes/mv_depth", rr.DepthImage(self._small(fused.mv_depth)))
        self.rec.log("keyframes/proxy_depth", rr.DepthImage(self._small(fused.depth)))
        self.rec.log("keyframes/count", rr.Image(self._small(fused.count).astype(np.uint8)))
        self.rec.log("keyframes/w_mv", rr.Image(self._small(fused.w_mv).astype(np.float32)))
        if mono_depth is not None:
            self.rec.log("keyframes/mono", rr.DepthImage(self._small(mono_depth).astype(np.float32)))

    def map(self, index: int, means: np.ndarray, scales: np.ndarray, quats: np.ndarray, opacities: np.ndarray,
            colors: np.ndarray) -> None:
        """The map's Gaussians (centres, scales as standard deviations, unit wxyz quaternions, opacities, RGB
        in [0, 1]) as solid ellipsoids of ELLIPSOID_SIGMAS standard deviations, the `max_points` most opaque."""
        self._time(index)
        keep = most_opaque(opacities, self.max_points)
        self.rec.log("world/map", self.rr.Ellipsoids3D(
            centers=means[keep], half_sizes=ELLIPSOID_SIGMAS * scales[keep], quaternions=quats[keep][:, [1, 2, 3, 0]],
            colors=np.clip(colors[keep], 0, 1), fill_mode="solid"))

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
    viz = settings_from(cfg["viz"], VizSettings, "viz")
    if viz.rerun == "off":
        return None
    return RerunLogger(viz.rerun, run_dir, camera.intrinsics, (camera.width, camera.height), viz.image_stride,
                       viz.max_points)
