"""From `graph.plugins` entries (and factories given in Python) to the run's `PluginSet`."""
from __future__ import annotations

import importlib

from fgslam.config import ConfigError
from fgslam.errors import FgslamError
from fgslam.plugins.base import GraphPlugin, RunView
from fgslam.plugins.plugin_set import PluginError, PluginSet
from fgslam.rundir import one_line

# short names of the built-in plug-ins (their settings: graph.<name> in configs/base.yaml)
BUILTINS = {
    "sparse_depth": "fgslam.plugins.sparse_depth:SparseDepth",
    "position_prior": "fgslam.plugins.position_prior:PositionPrior",
}


def resolve_factory(spec: str):
    """The factory a `graph.plugins` entry names: a built-in's short name or `package.module:factory`."""
    target = BUILTINS.get(spec, spec)
    module_name, colon, attribute = target.partition(":")
    if not (colon and module_name and attribute):
        raise ConfigError(f"graph.plugins: '{spec}' is neither a built-in plug-in ({', '.join(BUILTINS)}) nor "
                          "'package.module:factory'")
    try:
        module = importlib.import_module(module_name)
    except Exception as error:
        raise ConfigError(f"graph.plugins: plug-in '{spec}' cannot be imported ({one_line(error)})") from error
    factory = getattr(module, attribute, None)
    if not callable(factory):
        raise ConfigError(f"graph.plugins: plug-in '{spec}': module {module_name} has no callable '{attribute}'")
    return factory


def load_plugins(specs, run: RunView) -> PluginSet:
    """Each entry of `specs` (a `graph.plugins` string or a factory) called with `run`; each must return
    a `GraphPlugin`. An entry that cannot be imported is a ConfigError; a factory's bad settings or files
    keep their error type (fgslam.errors.FgslamError); anything else it raises is a PluginError; all name the
    plug-in."""
    plugins = []
    for spec in specs:
        label = spec if isinstance(spec, str) else getattr(spec, "__qualname__", repr(spec))
        factory = resolve_factory(spec) if isinstance(spec, str) else spec
        if not callable(factory):
            raise ConfigError(f"plugins: {spec!r} is neither a graph.plugins name nor a factory")
        try:
            plugin = factory(run)
        except FgslamError as error:        # bad settings or files: the same error, naming the plug-in
            raise type(error)(f"graph plug-in '{label}': {error}") from error
        except Exception as error:
            raise PluginError(f"graph plug-in '{label}' failed at set-up: {one_line(error)}") from error
        if not isinstance(plugin, GraphPlugin):
            raise PluginError(f"graph plug-in '{label}': its factory returned {type(plugin).__name__}, not a "
                              "fgslam.plugins.GraphPlugin")
        plugins.append((label, plugin))
    return PluginSet(plugins, run)
