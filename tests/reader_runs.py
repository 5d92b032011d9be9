"""End to end through a dataset reader: `fgslam run --tracking-only` on a dataset, and on a folder of the same
frames (the reference every reader's run is held to: a folder reads its PNGs and camera.yaml as they are).

Test modules import these (`from reader_runs import ...`)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

from fgslam.cli import main
from fgslam.data import read_tum_trajectory
from fgslam.pixels import from_pixels

TRACKING = ["--tracking-only", "-q", "data.size=null", "tracking.warmup=4", "viz.rerun=off"]


def write_folder(dataset, folder: Path) -> Path:
    """`dataset`'s frames as its reader delivers them (undistorted, at its size) as `folder/NNNNN.png`, with the
    camera.yaml of the pinhole camera they are in: a folder dataset of the same frames."""
    folder.mkdir(parents=True)
    for i in range(len(dataset)):
        pixels = np.round(dataset[i].image * 255).astype(np.uint8)
        assert np.array_equal(from_pixels(pixels), dataset[i].image), "a PNG holds the frame exactly"
        cv2.imwrite(str(folder / f"{i:05d}.png"), cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR))
    c = dataset.camera
    (folder / "camera.yaml").write_text(yaml.safe_dump({"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
                                                        "width": c.width, "height": c.height}))
    return folder


def track(data: Path, out: Path, *overrides: str) -> tuple[np.ndarray, np.ndarray]:
    """`fgslam run --tracking-only` on `data` into `out` (the frames at their own size): its trajectory.txt,
    (timestamps, camera-to-world poses)."""
    assert main(["run", "--data", str(data), "--out", str(out), *TRACKING, *overrides]) == 0
    return read_tum_trajectory(out / "trajectory.txt")
