"""The loader from a config section to a typed settings object (fgslam/settings/__init__.py)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from fgslam.config import ConfigError
from fgslam.settings import bounded, settings_from


@dataclass(frozen=True)
class Inner:
    seed: int
    spread: tuple[float, float] = (0.1, 0.2)


@dataclass(frozen=True)
class Example:
    mode: Literal["fast", "fine"]
    steps: int = bounded(ge=1)
    rate: float = bounded(gt=0.0, le=1.0)
    label: str | None
    on: bool
    offsets: tuple[int, ...]
    inner: Inner
    given: list[float] = field(default_factory=lambda: [1.0])

    def check(self, prefix: str) -> None:
        if self.mode == "fine" and self.steps < 3:
            raise ValueError(f"{prefix}.steps={self.steps}: mode fine needs >= 3")


GOOD = {"mode": "fast", "steps": 2, "rate": 1, "label": None, "on": True, "offsets": [-1, 2], "inner": {"seed": 4}}


def test_a_section_becomes_its_frozen_dataclass_with_ints_widened_lists_as_tuples_and_defaults_filled():
    settings = settings_from(GOOD, Example, "ex")
    assert settings == Example("fast", 2, 1.0, None, True, (-1, 2), Inner(4, (0.1, 0.2)), [1.0])
    assert isinstance(settings.rate, float) and isinstance(settings.offsets, tuple)
    with pytest.raises(AttributeError):
        settings.steps = 3


@pytest.mark.parametrize("change, message", [
    ({"mode": "slow"}, "ex.mode='slow': expected one of fast | fine"),
    ({"steps": 0}, "ex.steps=0: must be >= 1"),
    ({"steps": 1.5}, "ex.steps=1.5: expected an integer"),
    ({"steps": True}, "ex.steps=True: expected an integer"),
    ({"rate": 0}, "ex.rate=0.0: must be > 0.0"),
    ({"rate": 1.5}, "ex.rate=1.5: must be <= 1.0"),
    ({"rate": "x"}, "ex.rate='x': expected a number"),
    ({"label": 3}, "ex.label=3: expected a string or null"),
    ({"on": 1}, "ex.on=1: expected true or false"),
    ({"offsets": [1, "a"]}, "ex.offsets=[1, 'a']: expected a list of integers"),
    ({"offsets": 3}, "ex.offsets=3: expected a list of integers"),
    ({"inner": {"seed": 1, "spread": [1.0]}}, "ex.inner.spread=[1.0]: expected a list of 2 numbers"),
    ({"inner": {}}, "ex.inner.seed is missing"),
    ({"inner": 5}, "ex.inner=5: expected a section"),
    ({"extra": 1}, "unknown key 'ex.extra' (known here: mode, steps, rate"),
    ({"mode": "fine"}, "ex.steps=2: mode fine needs >= 3"),
])
def test_a_bad_value_is_a_config_error_naming_the_key(change, message):
    with pytest.raises(ConfigError) as error:
        settings_from({**GOOD, **change}, Example, "ex")
    assert message in str(error.value)


def test_a_missing_key_without_a_default_is_named():
    section = dict(GOOD)
    del section["on"]
    with pytest.raises(ConfigError, match="ex.on is missing"):
        settings_from(section, Example, "ex")
    with pytest.raises(ConfigError, match="ex: expected a section of key: value, got 3"):
        settings_from(3, Example, "ex")
