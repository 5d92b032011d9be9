"""Graph plug-ins for the tests, named as `plugin_fixtures:NAME` in `graph.plugins`."""
import numpy as np

from fgslam.plugins import GraphPlugin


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
