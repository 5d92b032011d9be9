"""From `graph.plugins` entries (and factories given in Python) to the run's `PluginSet`, each plug-in with
its own settings.

A factory may declare `Settings`, a frozen dataclass of its keys (fgslam/settings/__init__.py: types, bounds, defaults,
`check`). They are read from `graph.<name>`, `name` being a built-in's short name or the factory's own name
(`factory` of `package.module:factory`), and the factory is called as `factory(run, settings)`; one without
`Settings` as `factory(run)`. `check_graph` reads them all when the config is loaded, so a bad plug-in key
fails before a run starts.
"""
from __future__ import annotations

import importlib
from collections.abc import Mapping

from fgslam.errors import ConfigError, FgslamError, one_line
from fgslam.plugins.base import GraphPlugin, RunView
from fgslam.plugins.plugin_set import PluginError, PluginSet
from fgslam.settings import settings_from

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


def settings_name(spec) -> str:
    """The `graph.<name>` a plug-in's settings are read from: a built-in's short name, else the factory's own
    name (`factory` of `package.module:factory`, `__name__` of a factory given in Python)."""
    if isinstance(spec, str):
        return spec if spec in BUILTINS else spec.partition(":")[2]
    return getattr(spec, "__name__", "")


def plugin_settings(factory, name: str, graph: Mapping):
    """The factory's `Settings` read from `graph.<name>` (None for a factory without them)."""
    declared = getattr(factory, "Settings", None)
    return None if declared is None else settings_from(graph.get(name, {}), declared, f"graph.{name}")


def check_graph(graph: Mapping, plugins=()) -> None:
    """The `graph:` section as a run reads it, with `plugins` (factories given in Python) besides its own
    `graph.plugins`: every entry resolvable, the settings of the built-ins and of each listed plug-in that
    declares them read; ConfigError naming the first bad entry or key, or a `graph.<name>` nothing reads."""
    entries = graph.get("plugins")
    if not (isinstance(entries, (list, tuple)) and all(isinstance(entry, str) and entry for entry in entries)):
        raise ConfigError(f"graph.plugins: expected a list of names (sparse_depth, position_prior, "
                          f"package.module:factory), got {entries!r}")
    readers = {name: resolve_factory(name) for name in BUILTINS}
    for spec in [*entries, *plugins]:
        factory, name = resolve_factory(spec) if isinstance(spec, str) else spec, settings_name(spec)
        if getattr(factory, "Settings", None) is None or readers.get(name) is factory:
            continue
        if name in readers or name == "plugins":
            raise ConfigError(f"graph.plugins: plug-in '{spec}' would read its settings from graph.{name}, which "
                              "another plug-in reads (its factory needs another name)")
        readers[name] = factory
    unread = [key for key in graph if key != "plugins" and key not in readers]
    if unread:
        raise ConfigError(f"graph.{unread[0]}: no plug-in in graph.plugins reads these settings (a "
                          f"package.module:{unread[0]} plug-in reads them if it declares Settings)")
    for name, factory in readers.items():
        plugin_settings(factory, name, graph)


def load_plugins(specs, run: RunView) -> PluginSet:
    """Each entry of `specs` (a `graph.plugins` string or a factory) called with `run` (and its settings, if it
    declares them: module docstring); each must return a `GraphPlugin`. An entry that cannot be imported is a
    ConfigError; a factory's bad settings or files keep their error type (fgslam.errors.FgslamError); anything
    else it raises is a PluginError; all name the plug-in."""
    plugins = []
    for spec in specs:
        label = spec if isinstance(spec, str) else getattr(spec, "__qualname__", repr(spec))
        factory = resolve_factory(spec) if isinstance(spec, str) else spec
        if not callable(factory):
            raise ConfigError(f"plugins: {spec!r} is neither a graph.plugins name nor a factory")
        settings = plugin_settings(factory, settings_name(spec), run.config.get("graph", {}))
        try:
            plugin = factory(run) if settings is None else factory(run, settings)
        except FgslamError as error:        # bad settings or files: the same error, naming the plug-in
            raise type(error)(f"graph plug-in '{label}': {error}") from error
        except Exception as error:
            raise PluginError(f"graph plug-in '{label}' failed at set-up: {one_line(error)}") from error
        if not isinstance(plugin, GraphPlugin):
            raise PluginError(f"graph plug-in '{label}': its factory returned {type(plugin).__name__}, not a "
                              "fgslam.plugins.GraphPlugin")
        plugins.append((label, plugin))
    return PluginSet(plugins, run)
