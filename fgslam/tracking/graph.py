"""Keyframe graph: keyframes with their geometry and flow edges, kept whole for the backend.

The frontend optimises a sliding window of it; loop closure / global BA consume all of it. An edge
(i, j) says where keyframe i's grid pixels land in keyframe j (`target`, grid coords of j) and how
much to trust that (`weight`). Edges stay when their keyframes leave the window.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgslam.geometry import Sim3
from fgslam.pixels import from_pixels, to_pixels
from fgslam.tracking.geometry import (
    mean_flow_magnitude,
    pool_flow,
    predict_rotation_targets,
    predict_targets,
    targets_to_image_flow,
)

NEAREST_VIEWS = 64     # keyframes a candidate search tests per source keyframe (KeyframeGraph.nearest_views)


@dataclass
class Keyframe:
    id: int                       # position in the graph (0, 1, ...)
    frame: int                    # index of the input frame
    timestamp: float
    pixels: np.ndarray | None     # HxWx3 uint8 tracking image (`fgslam.pixels.to_pixels`); None in a graph built
                                  # without images (backend and plug-in tests)
    pose: np.ndarray              # 4x4 T_wc
    disparity: np.ndarray         # (h, w) inverse depth on the grid
    mono: np.ndarray | None = None          # (h, w) mono-prior depth on the grid
    scale_shift: np.ndarray | None = None   # [theta, gamma] of the mono prior

    @property
    def image(self) -> np.ndarray | None:
        """HxWx3 float32 in [0, 1]. Kept as 8 bits, the loaders' own values, so a keyframe holds a quarter of
        a float image for the whole run (the largest array it keeps)."""
        return None if self.pixels is None else from_pixels(self.pixels)


@dataclass
class Edge:
    i: int
    j: int
    target: np.ndarray            # (h, w, 2) grid coords in keyframe j
    weight: np.ndarray            # (h, w) in [0, 1]


@dataclass
class KeyframeGraph:
    intrinsics: tuple[float, float, float, float]     # of the grid
    keyframes: list[Keyframe] = field(default_factory=list)
    edges: dict[tuple[int, int], Edge] = field(default_factory=dict)   # change through set_edge / remove_edge
    _out: dict[int, dict[int, Edge]] = field(default_factory=dict, init=False, repr=False)   # i -> j -> edge

    def __post_init__(self) -> None:
        for edge in self.edges.values():
            self._out.setdefault(edge.i, {})[edge.j] = edge

    def add_keyframe(self, image: np.ndarray | None, **fields) -> Keyframe:
        """A new keyframe from its HxWx3 float `image` in [0, 1] (kept in 8 bits) and the other fields."""
        kf = Keyframe(id=len(self.keyframes), pixels=None if image is None else to_pixels(image), **fields)
        self.keyframes.append(kf)
        return kf

    def set_edge(self, edge: Edge) -> None:
        self.edges[(edge.i, edge.j)] = edge
        self._out.setdefault(edge.i, {})[edge.j] = edge

    def remove_edge(self, i: int, j: int) -> None:
        """Drop edge (i, j) if it exists."""
        if self.edges.pop((i, j), None) is not None:
            del self._out[i][j]

    @property
    def poses(self) -> np.ndarray:
        return np.stack([kf.pose for kf in self.keyframes])

    @property
    def disparities(self) -> np.ndarray:
        return np.stack([kf.disparity for kf in self.keyframes])

    def normalise_scale(self) -> float:
        """Median inverse depth 1 (GlORIE-SLAM's normalisation, with medians): translations and the mono
        prior's scale/shift are rescaled to match, so the flow cost is unchanged. Returns the factor applied
        to the translations (the median inverse depth before). Medians, per keyframe and over keyframes,
        because a mean follows a few runaway pixels: on TUM fr1/rpy one keyframe's mean reached 5e31 and
        a mean-normalised global BA collapsed every translation to zero."""
        scale = float(np.median([np.median(kf.disparity) for kf in self.keyframes]))
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"normalise_scale: median inverse depth must be finite and > 0, got {scale}")
        self.transform_world(Sim3(np.eye(3), np.zeros(3), scale))
        return scale

    def transform_world(self, similarity: Sim3) -> None:
        """Map the world by `similarity` (x -> s R x + t): every pose moves with it, inverse depths and the
        mono prior's scale/shift are divided by s, so the flow cost is unchanged."""
        for kf in self.keyframes:
            kf.pose = similarity.apply_poses(kf.pose)
            kf.disparity = kf.disparity / similarity.scale
            if kf.scale_shift is not None:
                kf.scale_shift = kf.scale_shift / similarity.scale

    def out_edges(self, i: int) -> list[Edge]:
        """Keyframe i's edges, by target id (an index: the graph's whole edge list is never scanned)."""
        return [edge for _, edge in sorted(self._out.get(i, {}).items())]

    def temporal_pairs(self, new: int, radius: int) -> list[tuple[int, int]]:
        """Both directions between `new` and the `radius` keyframes before it."""
        pairs = []
        for k in range(max(0, new - radius), new):
            pairs += [(k, new), (new, k)]
        return pairs

    def _overlap(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Keyframe i's predicted grid targets in j and where they land inside j; None below half overlap."""
        a, b = self.keyframes[i], self.keyframes[j]
        targets, valid = predict_targets(a.pose, b.pose, a.disparity, self.intrinsics)
        h, w = a.disparity.shape
        inside = valid & (targets[..., 0] >= 0) & (targets[..., 0] <= w - 1) \
            & (targets[..., 1] >= 0) & (targets[..., 1] <= h - 1)
        return None if inside.mean() < 0.5 else (targets, inside)

    def predicted_flow(self, i: int, j: int) -> float:
        """Mean grid flow that the current geometry predicts for edge (i, j); inf if i sees nothing of j."""
        overlap = self._overlap(i, j)
        return float("inf") if overlap is None else mean_flow_magnitude(*overlap)

    def predicted_parallax(self, i: int, j: int) -> float:
        """Mean grid displacement that edge (i, j)'s translation adds to its rotation; 0 without overlap.

        This is the part of the flow that measures depth and scale: a pure rotation moves every pixel
        the same whatever its depth.
        """
        return self._flow_and_parallax(i, j)[1]

    def _flow_and_parallax(self, i: int, j: int) -> tuple[float, float]:
        """(`predicted_flow`, `predicted_parallax`) of edge (i, j) from one prediction."""
        overlap = self._overlap(i, j)
        if overlap is None:
            return float("inf"), 0.0
        targets, inside = overlap
        a, b = self.keyframes[i], self.keyframes[j]
        rotated = predict_rotation_targets(a.pose, b.pose, a.disparity.shape, self.intrinsics)
        return mean_flow_magnitude(targets, inside), float(np.linalg.norm(targets - rotated, axis=-1)[inside].mean())

    def nearest_views(self, i: int, candidates, count: int = NEAREST_VIEWS) -> list[int]:
        """The `count` keyframes of `candidates` whose views are closest to keyframe i's, by the angle
        between optical axes (rad) plus the distance between centres over i's median depth, in id order.

        Candidate searches (proximity, parallax and loop pairs) predict the flow of each pair they test,
        about 0.1 ms a pair; testing only the nearest views keeps a search's cost fixed however long the
        video is. A pair that would pass a flow test sees the same scene from nearby, so it ranks high."""
        candidates = np.asarray(list(candidates), dtype=np.int64)
        if len(candidates) <= count:
            return candidates.tolist()
        poses = np.stack([self.keyframes[k].pose for k in candidates])
        ref = self.keyframes[i]
        cos = np.clip(poses[:, :3, 2] @ ref.pose[:3, 2], -1.0, 1.0)
        depth = 1.0 / max(float(np.median(ref.disparity)), 1e-12)
        score = np.arccos(cos) + np.linalg.norm(poses[:, :3, 3] - ref.pose[:3, 3], axis=1) / depth
        return np.sort(candidates[np.argsort(score, kind="stable")[:count]]).tolist()

    def proximity_pairs(self, new: int, radius: int, max_flow: float, nms: int,
                        max_edges: int) -> list[tuple[int, int]]:
        """Older keyframes beyond the temporal radius that `new` should see, closest predicted flow first.

        Non-maximum suppression: once keyframe k is chosen, k-nms..k+nms are not, so the few edges
        spread over distinct revisits instead of piling onto one. Returns both directions per pick.
        """
        candidates = []
        for k in self.nearest_views(new, range(0, new - radius)):
            flow = max(self.predicted_flow(new, k), self.predicted_flow(k, new))
            if flow < max_flow:
                candidates.append((flow, k))
        return self._pick(new, sorted(candidates), nms, max_edges)

    def parallax_pairs(self, new: int, radius: int, max_flow: float, nms: int, max_edges: int,
                       exclude: tuple[int, ...] = ()) -> list[tuple[int, int]]:
        """Older keyframes beyond the temporal radius with the most predicted parallax to `new`.

        On handheld, rotation-heavy motion consecutive keyframes are millimetres apart, so temporal edges
        pin the scale only weakly and it drifts; an edge to an older (held) keyframe that the camera has
        since moved away from ties the new pose to geometry seen from a longer baseline. Candidates need
        half overlap, a predicted flow below `max_flow` both ways and some parallax (a pure rotation has
        none); NMS as in `proximity_pairs`, also against the keyframes in `exclude` (picked already).
        """
        candidates = []
        for k in self.nearest_views(new, range(0, new - radius)):
            (flow_to, parallax_to), (flow_from, parallax_from) = (self._flow_and_parallax(new, k),
                                                                  self._flow_and_parallax(k, new))
            parallax = min(parallax_to, parallax_from)
            if max(flow_to, flow_from) < max_flow and parallax > 1e-6:
                candidates.append((-parallax, k))
        return self._pick(new, sorted(candidates), nms, max_edges, exclude)

    def _pick(self, new: int, ranked: list[tuple[float, int]], nms: int, max_edges: int,
              exclude: tuple[int, ...] = ()) -> list[tuple[int, int]]:
        """The first `max_edges` of `ranked` (score, k) that are new and more than `nms` ids from each
        other and from `exclude`."""
        chosen: list[int] = []
        for _, k in ranked:
            if len(chosen) >= max_edges:
                break
            if all(abs(k - c) > nms for c in [*chosen, *exclude]) and (new, k) not in self.edges:
                chosen.append(k)
        return [pair for k in sorted(chosen) for pair in ((k, new), (new, k))]


def measure_edge(graph: KeyframeGraph, flow, i: int, j: int, border: int = 0) -> Edge:
    """Flow edge (i, j) from the flow method seeded with the flow the current geometry predicts: the
    tracker's edges and the backend's loop edges alike, so that both mean the same. Pass the tracker's
    `border` (`tracking.flow_border`), else the flow that DIS shortens near the image border
    (`border_mask`) enters with full weight."""
    a, b = graph.keyframes[i], graph.keyframes[j]
    result = flow(a.image, b.image, init_flow=_predicted_flow(graph, i, j))
    return _pooled_edge(graph, i, j, result, border)


def measure_edges(graph: KeyframeGraph, flow, pairs, border: int = 0) -> list[Edge]:
    """`measure_edge` for every pair; a pair wanted in both directions is measured once as a pair
    (`FlowEstimator.pair`), each direction the other's consistency check: half the flow estimates."""
    wanted = list(dict.fromkeys(pairs))
    done: dict[tuple[int, int], Edge] = {}
    for i, j in wanted:
        if (i, j) in done:
            continue
        if (j, i) in wanted and i != j:
            a, b = graph.keyframes[i], graph.keyframes[j]
            forward, backward = flow.pair(a.image, b.image, _predicted_flow(graph, i, j), _predicted_flow(graph, j, i))
            done[(i, j)] = _pooled_edge(graph, i, j, forward, border)
            done[(j, i)] = _pooled_edge(graph, j, i, backward, border)
        else:
            done[(i, j)] = measure_edge(graph, flow, i, j, border)
    return [done[pair] for pair in wanted]


def _stride(graph: KeyframeGraph, i: int) -> int:
    kf = graph.keyframes[i]
    return kf.pixels.shape[0] // kf.disparity.shape[0]


def _predicted_flow(graph: KeyframeGraph, i: int, j: int) -> np.ndarray:
    """The image-resolution flow i -> j the current poses and i's depths predict (a flow method's seed)."""
    a, b = graph.keyframes[i], graph.keyframes[j]
    predicted, _ = predict_targets(a.pose, b.pose, a.disparity, graph.intrinsics)
    return targets_to_image_flow(predicted, _stride(graph, i), (a.pixels.shape[1], a.pixels.shape[0]))


def _pooled_edge(graph: KeyframeGraph, i: int, j: int, result, border: int) -> Edge:
    target, weight = pool_flow(result.flow, result.confidence, _stride(graph, i), border)
    return Edge(i, j, target, weight)
