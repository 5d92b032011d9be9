"""One loader from a config section to a typed, frozen settings object.

Each section of `configs/base.yaml` (and each graph plug-in's `graph.<name>`) is read by `settings_from` into
a frozen dataclass that declares the section's keys as its fields:

- the field's type says what a value may be: `bool`, `int`, `float` (an integer widens), `str`, `Literal[...]`
  for a closed set, `X | None`, `tuple[int, ...]` or `tuple[float, float]` (a YAML list), `Any`, or another
  such dataclass for a subsection;
- `bounded(ge=, gt=, le=, lt=)` as the field says its numeric range (None always passes);
- a `check(self, prefix)` method, where the class has one, says what one key needs of another; it raises
  ConfigError (or a ValueError of its own, e.g. `mapping.MapConfigError`, which becomes one).

The first bad key raises ConfigError naming it: `tracking.fixed_keyframes=3: must be <= 2`. Defaults live in
configs/base.yaml alone, so its sections' classes have none; a plug-in's settings, which base.yaml does not
list, carry theirs as field defaults.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

from fgslam.errors import ConfigError

T = TypeVar("T")
_BOUNDS = {"ge": (">=", lambda v, b: v >= b), "gt": (">", lambda v, b: v > b),
           "le": ("<=", lambda v, b: v <= b), "lt": ("<", lambda v, b: v < b)}


def bounded(*, ge=None, gt=None, le=None, lt=None, default=dataclasses.MISSING) -> Any:
    """A dataclass field whose value, unless None, must lie within the given bounds (and default to `default`,
    for a plug-in's settings: base.yaml's sections have no defaults in code)."""
    limits = {name: value for name, value in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt)) if value is not None}
    return dataclasses.field(default=default, metadata={"bounds": limits})


def key_of(prefix: str, name: str) -> str:
    """The dotted key of field `name` in the section at `prefix` ("" for the top level)."""
    return f"{prefix}.{name}" if prefix else name


def settings_from(section: Mapping, cls: type[T], prefix: str) -> T:
    """The `cls` that the config section at `prefix` (e.g. "tracking") gives; ConfigError naming the first key
    that is unknown, missing (and without a default), of the wrong type, not one of its `Literal` values, out of
    its bounds, or refused by `cls.check`."""
    if not isinstance(section, Mapping):
        raise ConfigError(f"{prefix or 'the config'}: expected a section of key: value, got {section!r}")
    declared = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [name for name in section if name not in declared]
    if unknown:
        raise ConfigError(f"unknown key '{key_of(prefix, unknown[0])}' (known here: {', '.join(declared)})")
    hints = typing.get_type_hints(cls)
    values = {}
    for name, f in declared.items():
        key = key_of(prefix, name)
        if name in section:
            values[name] = _value(key, section[name], hints[name])
            _check_bounds(key, values[name], f.metadata.get("bounds", {}))
        elif dataclasses.is_dataclass(hints[name]) and f.default is dataclasses.MISSING:
            values[name] = settings_from({}, hints[name], key)       # a subsection whose keys all have defaults
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key} is missing (no value given, and no default)")
    settings = cls(**values)
    check = getattr(settings, "check", None)
    if check is not None:
        try:
            check(prefix)
        except ConfigError:
            raise
        except ValueError as error:
            raise ConfigError(str(error)) from error
    return settings


def describe(hint) -> str:
    """What a value of type `hint` looks like, for messages."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Literal:
        return "one of " + " | ".join("null" if a is None else str(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(a) for a in args)
    if origin in (tuple, list):
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return f"a list of {len(args)} {_plural(args[0])}"
        return f"a list of {_plural(args[0])}"
    if dataclasses.is_dataclass(hint):
        return "a section of key: value"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string",
            type(None): "null"}.get(hint, str(hint))


def _plural(hint) -> str:
    return {int: "integers", float: "numbers", str: "strings"}.get(hint, describe(hint))


class _Mismatch(Exception):
    """A value that is not of the type looked at (the caller names the key and the type)."""


def _value(key: str, value, hint):
    """`value` as the field of type `hint` holds it (ints widened to floats, lists to tuples)."""
    try:
        return _convert(key, value, hint)
    except _Mismatch:
        raise ConfigError(f"{key}={value!r}: expected {describe(hint)}") from None


def _convert(key: str, value, hint):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin is Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise _Mismatch
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _convert(key, value, option)
            except _Mismatch:
                continue
        raise _Mismatch
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise _Mismatch
        return settings_from(value, hint, key)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise _Mismatch
        items = args[:1] * len(value) if origin is list or (len(args) == 2 and args[1] is Ellipsis) else args
        if len(items) != len(value):
            raise _Mismatch
        converted = [_convert(key, v, h) for v, h in zip(value, items)]
        return tuple(converted) if origin is tuple else converted
    if hint is type(None):
        if value is None:
            return None
        raise _Mismatch
    if hint not in (bool, int, float, str):
        raise TypeError(f"settings: {key} has a type the loader does not read ({hint})")
    if isinstance(value, bool) != (hint is bool):          # true is no number, 1 no boolean
        raise _Mismatch
    if hint is float and isinstance(value, int):
        return float(value)
    if not isinstance(value, hint):
        raise _Mismatch
    return value


def _check_bounds(key: str, value, bounds: dict) -> None:
    if value is None:
        return
    for name, bound in bounds.items():
        sign, holds = _BOUNDS[name]
        if not holds(value, bound):
            raise ConfigError(f"{key}={value!r}: must be {sign} {bound}")
