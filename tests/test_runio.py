import json

import numpy as np
import pytest

from fgslam.runtime.files import atomic_path, save_npy, write_json, write_text


def test_write_replaces_and_leaves_no_temporaries(tmp_path):
    target = tmp_path / "sub" / "metrics.json"
    write_json(target, {"a": np.float32(1.5), "b": np.arange(3)})
    write_json(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 2}
    assert [p.name for p in target.parent.iterdir()] == ["metrics.json"]
    save_npy(tmp_path / "x.npy", np.eye(2))
    assert np.array_equal(np.load(tmp_path / "x.npy"), np.eye(2))


def test_failed_write_keeps_previous_version(tmp_path):
    target = write_text(tmp_path / "trajectory.txt", "old\n")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectory.txt"]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask, mode):
    import os
    import stat
    old = os.umask(umask)
    try:
        path = write_text(tmp_path / "report.md", "x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == mode
