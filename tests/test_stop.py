"""Signals become a flag: nothing is raised where the signal lands, `check()` raises where the state is whole."""
import os
import signal

import pytest

from fgslam.console import stage
from fgslam.runtime.stop import STOP, Interrupted


def test_a_signal_is_a_flag_until_the_next_check(capfd):
    previous = signal.getsignal(signal.SIGINT)       # whatever the test process had (pytest, Ray, ...)
    with STOP.catching():
        STOP.at("frame loop, frame 3 of 9")
        os.kill(os.getpid(), signal.SIGTERM)          # handled in this thread at the next bytecode: no exception
        total = sum(range(1000))                      # work in progress goes on
        assert STOP.requested and total == 499500
        with pytest.raises(Interrupted, match="SIGTERM during frame loop, frame 3 of 9") as caught:
            STOP.check()
        assert caught.value.signame == "SIGTERM" and caught.value.where == "frame loop, frame 3 of 9"
        with STOP.holding():                          # writing what is finished: stages run through
            with stage("writing the map", False) as s:
                s.step()
        os.kill(os.getpid(), signal.SIGINT)           # a second signal is acknowledged, nothing more
        assert "stopping, writing what is finished" in capfd.readouterr().err
        with pytest.raises(Interrupted, match="during mesh"):
            with stage("mesh", False):
                pass
    assert not STOP.requested                         # reset, and the previous handlers are back
    assert signal.getsignal(signal.SIGINT) is previous


def test_a_stage_step_is_a_stop_point():
    with STOP.catching():
        with pytest.raises(Interrupted, match="during refinement"):
            with stage("refinement", False, total=5) as s:
                for i in s.each(range(5)):
                    if i == 1:
                        STOP.request(signal.SIGINT)
        assert i == 1
