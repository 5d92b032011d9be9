"""Input files are checked line by line; a frame that carries no information is a warning and a count."""
from __future__ import annotations

import json
import re
import shutil

import cv2
import numpy as np
import pytest

from fgslam.cli import main
from fgslam.data import DatasetError, read_tum_trajectory
from fgslam.data.synth import generate
from fgslam.data.tum import read_list

POSE = "0 0 0 0 0 0 1"


@pytest.mark.parametrize("lines, line, message", [
    ([f"1.0 {POSE}", f"2.0 {POSE}", f"2.0 {POSE}"], 3, "timestamp 2.0 does not increase (line 3 has 2.0)"),
    ([f"2.0 {POSE}", "# a comment", f"1.0 {POSE}"], 3, "does not increase (line 2 has 2.0)"),
    ([f"1.0 {POSE}", "2.0 0 0 nan 0 0 0 1"], 2, "expected 8 numbers"),
    ([f"1.0 {POSE}", "2.0 0 0 0 0 0 0"], 2, "expected 8 numbers"),
    ([f"1.0 {POSE}", "2.0 0 0 1e 0 0 0 1"], 2, "expected 8 numbers"),
])
def test_trajectory_files_name_the_bad_line(tmp_path, lines, line, message):
    path = tmp_path / "trajectory.txt"
    path.write_text("\n".join(["# timestamp tx ty tz qx qy qz qw", *lines]) + "\n")
    with pytest.raises(DatasetError, match=rf"trajectory.txt:{line + 1}: .*{re.escape(message)}"):
        read_tum_trajectory(path)


def test_tum_lists_name_the_bad_line(tmp_path):
    path = tmp_path / "rgb.txt"
    path.write_text("# color images\n1.0 rgb/1.png\n0.5 rgb/0.png\n")
    with pytest.raises(DatasetError, match=r"rgb.txt:3: timestamp 0.5 does not increase"):
        read_list(path, 2)
    path.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 inf 1\n")
    with pytest.raises(DatasetError, match=r"rgb.txt:2: expected 8 numbers"):
        read_list(path, 8, numeric=True)
    assert read_list(path, 8)[0].tolist() == [1.0, 2.0]        # only the timestamps are numbers in an image list


def test_a_frame_of_one_value_is_a_warning_and_a_count(tmp_path, capfd):
    scene = generate(tmp_path / "scene", frames=10, size=(96, 72), seed=9)
    black = sorted((scene / "rgb").iterdir())[6]
    cv2.imwrite(str(black), np.zeros((72, 96, 3), np.uint8))
    out = tmp_path / "run"
    assert main(["run", "--config", "synthetic", "--data", str(scene), "--out", str(out), "-q", "--tracking-only",
                 "tracking.warmup=3", "viz.rerun=off"]) == 0
    assert "frame 6 (timestamp " in capfd.readouterr().err
    assert "it carries no information" in (out / "run.log").read_text()
    assert json.loads((out / "metrics.json").read_text())["uninformative_frames"] == 1
    assert json.loads((out / "run_info.json").read_text())["uninformative_frames"] == [6]
    shutil.rmtree(out)
