"""Graph plug-ins for the tests, named as `plugin_fixtures:NAME` in `graph.plugins`."""
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fgslam.plugins import GraphPlugin
from fgslam.settings import bounded


class _Calls(GraphPlugin):
    """Answers `answer()` to pose_factors, or raises from its `fail_after`-th call on."""

    fail_after = None

    def __init__(self, run):
        self.calls = 0

    def answer(self):
        return []

    def pose_factors(self, run, keyframes):
        self.calls += 1
        if self.fail_after is not None and self.calls >= self.fail_after:
            raise ValueError("the wheel odometry log ended")
        return self.answer()


class Raising(_Calls):
    fail_after = 3


class NotAFactor(_Calls):
    def answer(self):
        return [np.zeros(3)]


def raising(run):
    return Raising(run)


def not_a_factor(run):
    return NotAFactor(run)


def not_a_plugin(run):
    return "a string"


@dataclass(frozen=True)
class OdometrySettings:
    """`graph.odometry.*`: the settings of a plug-in from outside the package, which configs/base.yaml does not
    list (so they carry their defaults)."""

    sigma: float = bounded(gt=0.0, default=0.1)
    mode: Literal["2d", "3d"] = "3d"
    log: str | None = None


class Odometry(_Calls):
    Settings = OdometrySettings

    def __init__(self, run, settings: OdometrySettings):
        super().__init__(run)
        self.settings = settings


def odometry(run, settings: OdometrySettings):
    return Odometry(run, settings)


odometry.Settings = OdometrySettings
sparse_depth = odometry          # the name of a built-in: its settings would be read from the built-in's section
