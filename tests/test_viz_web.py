"""`fgslam view RUN --web`: the scene it builds from a finished run, and the page in a real headless Chromium.

The browser test drives Debian's chromium (`make install` installs it) with Playwright, never a browser
Playwright downloads; WebGL runs on SwiftShader, the software renderer Chromium ships.
"""
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest
from plyfile import PlyData
from scipy.spatial.transform import Rotation

from fgslam.config import load_config
from fgslam.data.synth import generate
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.pipeline import run
from fgslam.viz.web import load_scene

CHROMIUM = "/usr/bin/chromium"
TINY = ["mapping.iters_per_keyframe=8", "mapping.final_iters=20", "tracking.warmup=4", "backend.every=3",
        "viz.rerun=off"]
MAP_FRACTION = 0.10     # of the page's pixels: the map's splats at least (here: 0.5)
MOVED_FRACTION = 0.05   # of the page's pixels that a drag of the view changes, at least


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("web")
    scene = generate(root / "scene", frames=16, size=(128, 96), seed=0)
    return run(load_config("synthetic", TINY + [f"data.path={scene}", f"out={root / 'run'}"]), progress=False)


def test_scene_is_the_runs_map_trajectory_and_keyframes(run_dir):
    scene = load_scene(run_dir)
    v = PlyData.read(str(run_dir / "gaussians.ply"))["vertex"]
    s = scene.splats
    assert len(s.centers) == v.count > 0
    np.testing.assert_allclose(s.centers, np.stack([v["x"], v["y"], v["z"]], axis=1), atol=1e-6)
    # covariance R diag(s^2) R^T, from the PLY's log-scales and wxyz quaternions independently
    R = Rotation.from_quat(np.stack([v["rot_1"], v["rot_2"], v["rot_3"], v["rot_0"]], axis=1)).as_matrix()
    variances = np.exp(2.0 * np.stack([v["scale_0"], v["scale_1"], v["scale_2"]], axis=1))
    np.testing.assert_allclose(s.covariances, np.einsum("nij,nj,nkj->nik", R, variances, R), rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(s.opacities[:, 0], 1 / (1 + np.exp(-v["opacity"])), atol=1e-6)
    assert 0.0 <= s.rgbs.min() and s.rgbs.max() <= 1.0
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    _, keyframes = read_tum_trajectory(run_dir / "keyframes.txt")
    np.testing.assert_allclose(scene.positions, poses[:, :3, 3])
    np.testing.assert_allclose(scene.keyframe_poses, keyframes)
    assert len(scene.thumbnails) == len(keyframes) and scene.thumbnails[0].shape == (96, 128, 3)
    assert scene.thumbnails[0].dtype == np.uint8 and scene.aspect == pytest.approx(128 / 96)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_page(url: str, server: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert server.poll() is None, server.communicate()
        try:
            with urllib.request.urlopen(url, timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    pytest.fail(f"nothing served at {url} within {timeout} s")


def _settled(page, timeout: float = 20.0) -> np.ndarray:
    """A screenshot (H, W, 3 BGR) once two taken 0.4 s apart are the same: the splats are sorted and drawn."""
    def shot():
        return cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR).astype(np.int16)

    previous, deadline = shot(), time.monotonic() + timeout
    while time.monotonic() < deadline:
        page.wait_for_timeout(400)
        current = shot()
        if np.array_equal(current, previous):
            return current
        previous = current
    pytest.fail("the page never stopped changing")


def _click_away(page, selector: str) -> None:
    """Click `selector`, then leave the panel, so that no hover highlight or tooltip stays in the screenshot."""
    page.locator(selector).click()
    page.mouse.move(5, 470)


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels that differ by more than 24 levels in some channel."""
    return float((np.abs(a - b).max(axis=2) > 24).mean())


@pytest.mark.timeout(180)
@pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK), reason=f"needs Debian's chromium at {CHROMIUM} "
                    "(`make install` installs it: apt-get install chromium)")
def test_browser_shows_the_map_follows_the_camera_and_the_server_stops_on_sigint(run_dir):
    pytest.importorskip("viser", reason="the viewer extra (`make install`) serves the page")
    playwright = pytest.importorskip("playwright.sync_api", reason="the dev extra (`make install`) drives chromium")
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "fgslam.cli", "view", str(run_dir), "--web", "--port", str(port)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_page(f"http://127.0.0.1:{port}", server)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=[
                "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
            page = browser.new_page(viewport={"width": 640, "height": 480})
            page.goto(f"http://127.0.0.1:{port}")
            for node in ("/map", "/trajectory", "/keyframes"):      # the scene tree lists what the server sent
                page.wait_for_selector(f'[data-scene-node="{node}"]', timeout=30000)
            shown = _settled(page)
            _click_away(page, '[data-scene-node="/map"] .tabler-icon-eye')       # hide the map in the scene tree
            hidden = _settled(page)
            assert _changed(shown, hidden) > MAP_FRACTION
            _click_away(page, '[data-scene-node="/map"] .tabler-icon-eye-off')
            assert _changed(shown, _settled(page)) < 0.01             # shown again: the same view
            page.mouse.move(150, 450)                                # drag in the view, away from the panel
            page.mouse.down()
            page.mouse.move(350, 380, steps=12)
            page.mouse.up()
            assert _changed(shown, _settled(page)) > MOVED_FRACTION
            browser.close()
        server.send_signal(signal.SIGINT)
        out, err = server.communicate(timeout=20)
    finally:
        if server.poll() is None:
            server.kill()
    assert server.returncode == 130, err
    assert f"at http://127.0.0.1:{port} " in out and "interrupted (SIGINT)" in err
    with pytest.raises(OSError):                                     # nothing listens there any more
        urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=2)
