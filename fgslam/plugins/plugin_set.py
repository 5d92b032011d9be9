"""The plug-ins of one run, as the solvers call them: each answer checked, each failure named."""
from __future__ import annotations

import gtsam
import numpy as np

from factors import DepthTerms
from fgslam.errors import FgslamError, one_line
from fgslam.geometry import Sim3
from fgslam.plugins.base import GAUGE_DIRECTIONS, GraphPlugin, RunView


class PluginError(FgslamError, RuntimeError):
    """A plug-in that raised or answered something the solvers cannot use (the message names it)."""


class PluginSet:
    """`(label, plugin)` pairs and the `RunView` they see; the label (its `graph.plugins` entry) names a
    plug-in in every error. An empty set adds nothing and normalises the scale as the run always has."""

    def __init__(self, plugins: list[tuple[str, GraphPlugin]] = (), run: RunView | None = None):
        self.plugins = list(plugins)
        self.run = run

    def __bool__(self) -> bool:
        return bool(self.plugins)

    @property
    def labels(self) -> list[str]:
        return [label for label, _ in self.plugins]

    @staticmethod
    def _call(label: str, plugin: GraphPlugin, method: str, *args):
        try:
            return getattr(plugin, method)(*args)
        except PluginError:
            raise
        except Exception as error:
            raise PluginError(f"graph plug-in '{label}' failed in {method}: {one_line(error)}") from error

    def pose_factors(self, graph, keyframes) -> list[gtsam.NonlinearFactor]:
        """Every plug-in's factors for the problem whose pose variables are those of `keyframes`."""
        if not self.plugins:
            return []
        keyframes, run = sorted(keyframes), self.run.at(graph)
        allowed = {run.keyframe(i).pose_key for i in keyframes}
        found = []
        for label, plugin in self.plugins:
            answer = self._call(label, plugin, "pose_factors", run, list(keyframes))
            try:
                factors = list(answer)
            except TypeError:
                raise PluginError(f"graph plug-in '{label}': pose_factors returned {type(answer).__name__}, "
                                  "not a list of gtsam factors") from None
            for factor in factors:
                if not isinstance(factor, gtsam.NonlinearFactor):
                    raise PluginError(f"graph plug-in '{label}': pose_factors returned a {type(factor).__name__}, "
                                      "not a gtsam factor")
                stray = [gtsam.DefaultKeyFormatter(k) for k in factor.keys() if k not in allowed]
                if stray:
                    raise PluginError(f"graph plug-in '{label}': a {type(factor).__name__} on {', '.join(stray)}, "
                                      "which are not poses of the problem's keyframes")
            found += factors
        return found

    def depth_terms(self, graph, keyframe: int) -> DepthTerms | None:
        """Every plug-in's depth terms on `keyframe`, combined (None when there are none)."""
        if not self.plugins:
            return None
        shape, run = graph.keyframes[keyframe].disparity.shape, self.run.at(graph)
        found = []
        for label, plugin in self.plugins:
            terms = self._call(label, plugin, "depth_terms", run, keyframe)
            if terms is None:
                continue
            if not isinstance(terms, DepthTerms) or terms.shape != shape:
                what = f"terms on a {terms.shape} grid" if isinstance(terms, DepthTerms) else type(terms).__name__
                raise PluginError(f"graph plug-in '{label}': depth_terms returned {what}, not factors.DepthTerms "
                                  f"on the keyframe's {shape} grid")
            found.append(terms)
        return DepthTerms.combine(found)

    def fixes(self) -> frozenset[str]:
        """Gauge directions the plug-ins' terms hold now (the global BA drops its priors on them)."""
        held = frozenset()
        for label, plugin in self.plugins:
            directions = frozenset(self._call(label, plugin, "fixes"))
            if not directions <= GAUGE_DIRECTIONS:
                raise PluginError(f"graph plug-in '{label}': fixes() returned {sorted(directions)}, expected a "
                                  f"subset of {sorted(GAUGE_DIRECTIONS)}")
            held |= directions
        return held

    def fix_gauge(self, graph) -> None:
        """Where the run fixes its scale: map the world into each plug-in's frame and units that can tell
        (in order, each seeing the world the one before left), else normalise the median inverse depth."""
        moved = False
        for label, plugin in self.plugins:
            similarity = self._call(label, plugin, "world", self.run.at(graph))
            if similarity is None:
                continue
            if not (isinstance(similarity, Sim3) and np.isfinite(similarity.matrix).all() and similarity.scale > 0):
                raise PluginError(f"graph plug-in '{label}': world() returned {similarity!r}, not a finite Sim3 "
                                  "with a positive scale")
            graph.transform_world(similarity)
            moved = True
        if not moved:
            graph.normalise_scale()
