"""The focal length that best explains a keyframe graph's flow: a profile search over the flow cost.

At each trial focal length every free pose and every inverse depth of the graph is re-solved by the
window's LM (keyframe 0 held), so the cost compared is the least the flow allows at that focal length
(a profile likelihood). Why a search and not a calibration variable inside `DenseFlowFactor`: the factor
solves each keyframe's depths inside itself (variable projection, hand-written numba Jacobians), so a
focal-length variable would need derivatives through that solve, for a single scalar that a dozen solves
pin down just as well; the profile's curvature at its minimum gives the uncertainty for free.

The focal length is determined where the flow needs it: a rotation's flow grows as f times the angle at
the centre but as (1 + x^2 / f^2) towards the border, so rotation (handheld footage, a car turning) fixes
it; a pure forward translation with no rotation leaves it almost free (the flow of a point is its
position times the translation over its depth, whatever f is).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gtsam
import numpy as np

from fgslam.graph import KeyframeGraph, pose_key
from fgslam.tracking.window import WindowOptimizer, WindowSettings

COST_BAND = 0.01
"""The uncertainty reported: half the range of focal lengths (relative) whose profile cost stays within this
fraction of the minimum. Dense pixels are correlated and their flow weights are confidences, not variances,
so a chi-square interval would be far too narrow; a relative cost band stays meaningful whatever the weights."""

FINEST_STEP = 0.012
"""The search stops halving its step below this (log scale: 1.2%); the parabola through the last three
points places the minimum well inside it."""

FIT_HALF_WIDTH = 0.025
"""The parabola is fitted to the solves within this (log scale: +-2.5%) of the lowest: the profile is close to
quadratic there (further out it is lopsided: a longer focal length costs more than a shorter one), and the
halving search has put about five solves inside it."""

MAX_LOST_PIXELS = 0.005
"""A solve that keeps depth information at 0.5% fewer pixels than the best-kept one is not compared
(FocalProfile.solved says why)."""

MAX_UNCERTAINTY = 0.05
"""An estimate whose 1% cost band is wider than +-5% is reported as not determined by the footage."""


@dataclass
class FocalEstimate:
    scale: float                 # focal length relative to the graph's (1: the graph's is best)
    uncertainty: float           # relative half-width of the 1% cost band (inf where the profile has no minimum)
    determined: bool             # interior minimum, positive curvature, uncertainty <= MAX_UNCERTAINTY
    reason: str                  # why not determined ('' if it is)
    profile: list[tuple[float, float]]   # (scale, cost) of every solve, in the order they were made
    at_bound: bool = False       # the lowest cost lies at a search bound (the minimum is further out)

    def as_dict(self) -> dict:
        return {"scale": self.scale, "uncertainty": self.uncertainty, "determined": self.determined,
                "at_bound": self.at_bound, "reason": self.reason,
                "profile": [[round(s, 6), c] for s, c in sorted(self.profile)]}


class ScaleGauge:
    """The terms the profile's solves add (in the place of a run's `PluginSet`): a prior holding the distance
    between keyframe 0 and the last keyframe where the solve starts it. With only keyframe 0's pose held the
    scale is free, and LM can run off along it into a degenerate solution (points behind a camera). The flow
    cost does not change along the scale, so holding it moves no optimum: unlike a prior on depths, which
    depend on the focal length through the parallax they were solved from."""

    SIGMA = 0.01         # of the distance

    def pose_factors(self, graph: KeyframeGraph, free_poses) -> list[gtsam.NonlinearFactor]:
        last = len(graph.keyframes) - 1
        if last not in free_poses or last == 0:
            return []
        origin = graph.keyframes[0].pose[:3, 3].copy()
        length = float(np.linalg.norm(graph.keyframes[last].pose[:3, 3] - origin))
        if not length > 0:
            return []

        def error(factor, values, jacobians):
            pose = values.atPose3(factor.keys()[0])
            offset = pose.translation() - origin
            distance = max(float(np.linalg.norm(offset)), 1e-12)
            if jacobians is not None:      # translation moves by R dv under a perturbation [dw, dv]
                jacobians[0] = np.concatenate([np.zeros(3), offset / distance @ pose.rotation().matrix()])[None]
            return np.array([distance - length])

        noise = gtsam.noiseModel.Isotropic.Sigma(1, self.SIGMA * length)
        return [gtsam.CustomFactor(noise, [pose_key(last)], error)]

    def depth_terms(self, graph: KeyframeGraph, keyframe: int):
        return None


class FocalProfile:
    """The graph's flow cost as a function of the focal length (scale of the graph's fx and fy).

    Each trial focal length is solved three times: from the nearest solve's poses carried over to it
    (`_carried`) with the scale held (`ScaleGauge`) and free, and, as the tracker's warm-up starts, from the
    rotations alone (`rotation_chain`) with every inverse depth at 1. On real opening frames the parallax is
    small and depth and translation are barely observed, so LM ends in different local minima from different
    starts, and the ones carried from the tracker's own solution keep its focal length's bias; each sound cost
    is one the flow allows at that focal length, so the lowest is the best bound on the profile. The graph is
    never changed."""

    def __init__(self, graph: KeyframeGraph, settings: WindowSettings, iterations: int):
        self.graph, self.iterations = graph, iterations
        self.optimizers = (WindowOptimizer(settings, ScaleGauge()), WindowOptimizer(settings))
        self.solves: dict[float, tuple[float, int, list[np.ndarray] | None]] = {}   # log s -> (cost, pixels, poses)

    @property
    def most_informative(self) -> int:
        return max((n for _, n, _ in self.solves.values()), default=0)

    def _sound(self, cost: float, informative: int) -> bool:
        """Not rejected by WindowOptimizer, and depth information kept at about as many pixels as the best-kept
        solve (within `MAX_LOST_PIXELS`): LM can push points behind a camera, which drops their residuals from
        the cost, so such a cost is over fewer pixels and lower for it, not because the focal length explains
        the flow better."""
        return math.isfinite(cost) and informative >= (1.0 - MAX_LOST_PIXELS) * self.most_informative

    @property
    def solved(self) -> dict[float, float]:
        """log scale -> cost of every sound solve, inf for the others."""
        return {s: c if self._sound(c, n) else math.inf for s, (c, n, _) in self.solves.items()}

    def cost(self, log_scale: float) -> float:
        """The least sound flow cost at focal scale exp(`log_scale`) (class docstring)."""
        if log_scale in self.solves:
            return self.solved[log_scale]
        near = self._nearest(log_scale)
        starts = [_carried(self.graph.poses, math.exp(-log_scale))] if near is None else \
            [_carried(self.solves[near][2], math.exp(near - log_scale))]
        candidates = self._solve_from(log_scale, starts[0])
        candidates += self._solve_from(log_scale, rotation_chain(self.graph, self._intrinsics(log_scale)),
                                       self.optimizers[1:], flat=True)   # no translation: the gauge has no distance
        most = max([self.most_informative] + [n for _, n, _ in candidates])
        sound = [c for c in candidates if math.isfinite(c[0]) and c[1] >= (1.0 - MAX_LOST_PIXELS) * most]
        self.solves[log_scale] = min(sound, key=lambda c: c[0]) if sound else (math.inf, 0, None)
        return self.solved[log_scale]

    def _solve_from(self, log_scale: float, poses, optimizers=None, flat: bool = False) -> list:
        """(cost, informative pixels, poses) of one solve per optimiser (default: scale held, scale free) from
        `poses`; `flat`: every inverse depth at 1, as the tracker's warm-up starts, instead of the graph's."""
        found = []
        for optimizer in optimizers or self.optimizers:
            trial = self._trial_graph(log_scale, poses, flat)
            report = optimizer.optimize(trial, list(range(len(trial.keyframes))), {0}, "poses", self.iterations)
            found.append((report.cost_after, report.informative, [kf.pose for kf in trial.keyframes])
                         if report.accepted else (math.inf, 0, None))
        return found

    def _nearest(self, log_scale: float) -> float | None:
        finite = [s for s, c in self.solved.items() if math.isfinite(c)]
        return min(finite, key=lambda s: abs(s - log_scale)) if finite else None

    def _intrinsics(self, log_scale: float) -> tuple[float, float, float, float]:
        fx, fy, cx, cy = self.graph.intrinsics
        return fx * math.exp(log_scale), fy * math.exp(log_scale), cx, cy

    def _trial_graph(self, log_scale: float, poses: list[np.ndarray], flat: bool = False) -> KeyframeGraph:
        """A graph sharing the edges, with the scaled focal length and `poses` (`flat`: every inverse depth 1);
        copies of the keyframes: the optimiser assigns new arrays to their fields, so the original's stay as
        they are."""
        keyframes = [dataclasses.replace(kf, pose=poses[k], disparity=np.ones_like(kf.disparity) if flat
                                         else kf.disparity) for k, kf in enumerate(self.graph.keyframes)]
        return KeyframeGraph(self._intrinsics(log_scale), keyframes, dict(self.graph.edges))

    @property
    def points(self) -> list[tuple[float, float]]:
        return [(math.exp(s), c) for s, c in self.solved.items()]


def rotation_only_focal(graph: KeyframeGraph, bounds=(0.4, 2.5), samples: int = 61) -> float:
    """The focal-length scale (relative to `graph.intrinsics`) under which every edge's flow is best explained
    by a rotation alone, the starting point of the profile search.

    Self-calibration of a rotating camera: per edge the rotation is the orthogonal Procrustes fit of the
    pixels' bearing vectors to their targets' (closed form), and the cost is the weighted squared pixel error of
    the rotated bearings, each pixel's capped at the window's Huber threshold's scale, so that parallax and bad
    flow count as outliers. It needs no depths and no LM, so it cannot stall in a local minimum the way the
    profile's solves can when the opening frames have little parallax; translation biases it, which is what the
    profile search after it corrects."""
    fx, fy, cx, cy = graph.intrinsics
    scales = np.exp(np.linspace(math.log(bounds[0]), math.log(bounds[1]), samples))
    edges = list(graph.edges.values())
    if not edges:
        return 1.0
    h, w = edges[0].weight.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    costs = [sum(_rotation_cost(e, u, v, (fx * s, fy * s, cx, cy)) for e in edges) for s in scales]
    best = int(np.argmin(costs))
    if 0 < best < samples - 1:                 # parabola through the best sample and its neighbours (log scale)
        x = np.log(scales[best - 1 : best + 2])
        a, b, _ = np.polyfit(x, costs[best - 1 : best + 2], 2)
        if a > 0:
            return float(math.exp(np.clip(-b / (2 * a), x[0], x[-1])))
    return float(scales[best])


ROTATION_CAP = 2.0
"""Grid pixels at which a pixel's error stops growing in `rotation_only_focal` (parallax and bad flow)."""


def _bearings(edge, u, v, intrinsics):
    """Unit bearing vectors of an edge's weighted source pixels and of their flow targets, and the weights."""
    fx, fy, cx, cy = intrinsics
    use = edge.weight > 0
    ones = np.ones(int(use.sum()))
    source = np.stack([(u[use] - cx) / fx, (v[use] - cy) / fy, ones], axis=1)
    target = np.stack([(edge.target[..., 0][use] - cx) / fx, (edge.target[..., 1][use] - cy) / fy, ones], axis=1)
    return (source / np.linalg.norm(source, axis=1, keepdims=True),
            target / np.linalg.norm(target, axis=1, keepdims=True), edge.weight[use], use)


def _procrustes(source, target, weight) -> np.ndarray:
    """The rotation R (3x3) minimising sum weight |target - R source|^2 (orthogonal Procrustes)."""
    U, _, Vt = np.linalg.svd((target * weight[:, None]).T @ source)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def _rotation_cost(edge, u, v, intrinsics) -> float:
    if (edge.weight > 0).sum() < 10:
        return 0.0
    fx, fy, cx, cy = intrinsics
    source, target, weight, use = _bearings(edge, u, v, intrinsics)
    robust = np.ones_like(weight)
    for _ in range(3):                         # IRLS: Procrustes, then down-weight the pixels it cannot explain
        rotated = source @ _procrustes(source, target, weight * robust).T
        with np.errstate(divide="ignore", invalid="ignore"):
            du = fx * rotated[:, 0] / rotated[:, 2] + cx - edge.target[..., 0][use]
            dv = fy * rotated[:, 1] / rotated[:, 2] + cy - edge.target[..., 1][use]
        error = np.nan_to_num(np.hypot(du, dv), nan=1e6, posinf=1e6)
        robust = np.minimum(1.0, ROTATION_CAP / np.maximum(error, 1e-12))
    return float(np.sum(weight * np.minimum(error, ROTATION_CAP) ** 2))


def rotation_chain(graph: KeyframeGraph, intrinsics) -> list[np.ndarray]:
    """Poses T_wc that start a solve from nothing the tracker estimated: keyframe 0 where it is, each next one
    turned by the Procrustes rotation of the edge from its predecessor (under `intrinsics`), no translation."""
    h, w = graph.keyframes[0].disparity.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    poses = [np.asarray(graph.keyframes[0].pose, dtype=np.float64).copy()]
    for k in range(1, len(graph.keyframes)):
        edge = graph.edges.get((k - 1, k))
        pose = poses[-1].copy()
        if edge is not None and (edge.weight > 0).sum() >= 10:
            source, target, weight, _ = _bearings(edge, u, v, intrinsics)
            pose[:3, :3] = poses[-1][:3, :3] @ _procrustes(source, target, weight).T    # R_wk = R_w(k-1) R_(k)(k-1)^T
        poses.append(pose)
    return poses


def _carried(poses, ratio: float) -> list[np.ndarray]:
    """`poses` (T_wc) as a focal length `ratio` times shorter sees them: each keyframe's rotation angle and
    translation from keyframe 0 times `ratio`. To first order a rotation's flow is f x angle and a translation's
    f x t / Z, so the carried poses predict the same flow at the new focal length and LM starts near its
    optimum; started from the uncarried poses it stalls in another local minimum on real footage."""
    base = np.asarray(poses[0])
    carried = []
    for pose in poses:
        relative = np.linalg.inv(base) @ np.asarray(pose)
        rotation = gtsam.Rot3.Expmap(ratio * gtsam.Rot3.Logmap(gtsam.Rot3(relative[:3, :3]))).matrix()
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = rotation, ratio * relative[:3, 3]
        carried.append(base @ step)
    return carried


def estimate_focal(graph: KeyframeGraph, settings: WindowSettings, iterations: int, bounds=(0.5, 2.0),
                   step: float = 0.1) -> FocalEstimate:
    """The focal-length scale (relative to `graph.intrinsics`, within `bounds`) that minimises the flow cost
    (`_minimise` in log scale: the vertex is the estimate, the 1% cost band the uncertainty)."""
    profile = FocalProfile(graph, settings, iterations)
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    vertex, band, failure = _minimise(profile, lo, hi, step, FINEST_STEP, FIT_HALF_WIDTH)
    points = profile.points
    if failure == "none":
        return FocalEstimate(1.0, math.inf, False, "no focal length gave a sound solve of the opening frames", points)
    if failure == "bound":
        return FocalEstimate(math.exp(vertex), math.inf, False, "the lowest cost is at the search bound "
                             f"({bounds[0]:.2f}-{bounds[1]:.2f} x the starting focal length)", points, at_bound=True)
    if failure == "flat":
        return FocalEstimate(math.exp(vertex), math.inf, False, "the flow cost has no minimum in the focal "
                             "length (flat profile)", points)
    uncertainty = math.exp(min(band, 5.0)) - 1.0
    determined = uncertainty <= MAX_UNCERTAINTY
    reason = "" if determined else (f"focal lengths within +-{100 * uncertainty:.0f}% explain the flow within "
                                    f"{100 * COST_BAND:.0f}% of the best (too little rotation for it)")
    return FocalEstimate(math.exp(vertex), uncertainty, determined, reason, points)


def _minimise(profile: FocalProfile, lo: float, hi: float, step: float, finest: float, half_width: float):
    """(vertex, band, failure) of `profile` over its parameter x in [lo, hi], starting at x = 0.

    Walks a grid of `step` out from 0 in both directions until the cost has risen over two steps past the
    lowest (or a bound), then halves the step around the lowest point until it is under `finest`, and fits a
    least-squares parabola to the sound solves within `half_width` of the lowest, dropping outliers: a solve
    that LM ended in another local minimum sits off the profile by more than its neighbours and would otherwise
    bend the fit. `band` is the half-width of the x range whose cost stays within COST_BAND of the vertex's;
    `failure` is '' or why there is no vertex: 'none' (no sound solve), 'bound' (the lowest cost at a bound,
    `vertex` is its x), 'flat' (no curvature)."""
    profile.cost(0.0)
    for direction in (1.0, -1.0):
        k, rises = 0, 0
        while rises < 2:
            k += 1
            x = direction * k * step
            if not lo - 1e-9 <= x <= hi + 1e-9:
                break
            best = min(profile.solved.values())
            rises = rises + 1 if profile.cost(x) > best else 0
    h = step
    while h > finest:
        solved = profile.solved
        best_x = min(solved, key=solved.get)
        h /= 2
        for x in (best_x - h, best_x + h):
            if lo - 1e-9 <= x <= hi + 1e-9:
                profile.cost(x)
    costs = {x: c for x, c in profile.solved.items() if math.isfinite(c)}
    if not costs:
        return 0.0, math.inf, "none"
    best_x = min(costs, key=costs.get)
    if not any(x < best_x for x in costs) or not any(x > best_x for x in costs):
        return best_x, math.inf, "bound"
    near = sorted((x, c) for x, c in costs.items() if abs(x - best_x) <= half_width)
    if len(near) < 3:      # only the coarse grid around it: the three nearest
        near = sorted(sorted(costs.items(), key=lambda xc: abs(xc[0] - best_x))[:3])
    x, y = (np.array(v, dtype=np.float64) for v in zip(*near))
    coefficients = np.polyfit(x, y, 2)
    while len(x) > 4:
        residual = np.abs(y - np.polyval(coefficients, x))
        worst = int(np.argmax(residual))
        if residual[worst] <= 3.0 * np.median(residual) + 1e-9 * abs(y).max():
            break
        x, y = np.delete(x, worst), np.delete(y, worst)
        coefficients = np.polyfit(x, y, 2)
    a, b, _ = coefficients
    if not a > 0:
        return best_x, math.inf, "flat"
    vertex = float(np.clip(-b / (2 * a), x.min(), x.max()))
    minimum = float(np.polyval(coefficients, vertex))
    return vertex, math.sqrt(COST_BAND * max(minimum, 1e-12) / a), ""
