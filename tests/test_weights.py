"""Weights lookup order: the config key, then $FGSLAM_WEIGHTS's folders, then the user cache folder."""
import pytest

from fgslam.runtime import weights
from fgslam.runtime.weights import find_weights


def _pydnet(folder):
    path = folder / "pydnet" / "optimized_pydnet++.tflite"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"")
    return path


def test_lookup_order_and_report(tmp_path, monkeypatch):
    first, second, cache = tmp_path / "a", tmp_path / "b", tmp_path / "xdg"
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    monkeypatch.setenv("FGSLAM_WEIGHTS", f"{first}:{second}")
    with pytest.raises(FileNotFoundError, match=r"pydnet weights not found: set mono.weights, or put them at one of "
                                                rf"{first}/pydnet/optimized_pydnet\+\+.tflite, {second}/pydnet"):
        find_weights("pydnet")
    in_cache = _pydnet(cache / "fgslam" / "weights")
    assert find_weights("pydnet") == in_cache
    in_second = _pydnet(second)
    assert find_weights("pydnet") == in_second
    in_first = _pydnet(first)
    assert find_weights("pydnet") == in_first
    assert find_weights("pydnet", tmp_path / "given.tflite") == tmp_path / "given.tflite"  # the key, even if absent
    report = weights.report()
    assert report["pydnet"]["found"] == str(in_first)
    assert report["pydnet"]["searched"] == [str(in_first), str(in_second), str(in_cache)]
    assert report["spynet"]["found"] is None        # a folder without modelL1_F.t7 is not SPyNet's
    assert set(report) == {"spynet", "pydnet", "raft"}


def test_the_networks_use_the_lookup(tmp_path, monkeypatch):
    from fgslam.flow import make_flow
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("FGSLAM_WEIGHTS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=rf"spynet weights not found: set tracking.weights, or put them at "
                                                rf"one of {tmp_path}/spynet"):
        make_flow("spynet")
