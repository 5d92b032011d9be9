"""Graph plug-ins: users' own GTSAM factors and depth terms in every problem the SLAM run solves.

    graph.plugins: [sparse_depth, position_prior, "package.module:factory"]   # config, or
    fgslam.run(cfg, plugins=[factory, "sparse_depth"])                       # Python

A factory is called once with a `RunView` (and its `Settings`, from `graph.<name>`, if it declares them:
loading.py) and returns a `GraphPlugin` (base.py says what a plug-in contributes, and how one that fixes
scale or position takes part in the gauge). Built-ins:
`sparse_depth` (metric depth samples -> metric scale) and `position_prior` (position fixes).
"""
from fgslam.plugins.base import GraphPlugin, KeyframeView, RunView
from fgslam.plugins.loading import BUILTINS, load_plugins
from fgslam.plugins.plugin_set import PluginError, PluginSet

__all__ = ["BUILTINS", "GraphPlugin", "KeyframeView", "PluginError", "PluginSet", "RunView", "load_plugins"]
