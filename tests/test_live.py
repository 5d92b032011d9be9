"""`fgslam.stream`: a pose per frame as soon as it is tracked, from a dataset, (timestamp, image) pairs or a
cv2.VideoCapture, and the same run as `fgslam run` once finished; `pipeline.realtime`: frames at their pace,
the ones tracking falls behind dropped and reported."""
from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest

import fgslam
from fgslam.cli import main
from fgslam.config import CONFIG_DIR, ConfigError, load_config
from fgslam.data import Camera, DatasetError, open_dataset
from fgslam.data.base import WrappedDataset, read_rgb
from fgslam.data.synth import generate
from fgslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from fgslam.live.realtime import NewestOnly, played
from fgslam.pipeline import run

FRAMES = 60                  # 30 Hz: the synthetic generator's frame rate
SEQUENTIAL = ["tracking.warmup=4", "backend.every=3", "viz.rerun=off", "pipeline.mode=sequential"]
TRACKING_ONLY = [*SEQUENTIAL, "mapping.enabled=false"]
TINY_MAP = ["mapping.iters_per_keyframe=8", "mapping.final_iters=20"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("live") / "scene", frames=FRAMES, size=(128, 96), seed=1)


@pytest.fixture(scope="module")
def offline(scene, tmp_path_factory):
    """`fgslam run --tracking-only` in sequential mode: the trajectory every other run here is held to."""
    out = tmp_path_factory.mktemp("offline") / "run"
    assert main(["run", "--config", "synthetic", "--data", str(scene), "--out", str(out), "--tracking-only", "-q",
                 *SEQUENTIAL]) == 0
    return out


def _metrics(run_dir) -> tuple[dict, dict]:
    return (json.loads((run_dir / "metrics.json").read_text()), json.loads((run_dir / "run_info.json").read_text()))


def _tum_text(tmp_path, name, timestamps, poses) -> str:
    return write_tum_trajectory(tmp_path / name, timestamps, poses).read_text()


class CountingDataset(WrappedDataset):
    """A dataset that counts the frames read from it."""

    def __init__(self, dataset):
        self._dataset, self.reads = dataset, 0

    def __getitem__(self, index):
        self.reads += 1
        return self._dataset[index]


def counting_pairs(dataset, counter: list):
    """(timestamp, RGB uint8) pairs of `dataset`'s files, each read counted in `counter`."""
    for i, path in enumerate(dataset._rgb_paths):
        counter.append(i)
        yield float(dataset.timestamps[i]), read_rgb(path)


def _consume(live_run, reads) -> tuple[list, list, dict]:
    """The results, the reads made when each arrived, and the keyframe poses a caller holds (corrections applied)."""
    results, reads_then, held = [], [], {}
    for result in live_run:
        results.append(result)
        reads_then.append(reads())
        if result.is_keyframe:
            held[result.index] = result.pose
        held.update(result.corrections)
    return results, reads_then, held


@pytest.mark.parametrize("kind", ["dataset", "pairs"])
def test_poses_come_while_the_run_goes_on_and_end_as_fgslam_runs(scene, offline, tmp_path, kind):
    dataset = open_dataset(scene)
    if kind == "dataset":
        source = CountingDataset(dataset)
        live = fgslam.stream(load_config("synthetic", TRACKING_ONLY), source)
        reads = lambda: source.reads        # noqa: E731
    else:
        counter = []
        live = fgslam.stream(load_config("synthetic", TRACKING_ONLY), counting_pairs(dataset, counter),
                             camera=list(dataset.camera.intrinsics))
        reads = lambda: len(counter)        # noqa: E731
    results, reads_then, held = _consume(live, reads)
    assert reads_then[0] == 1 < 10                                      # the first pose before frame 1 is read
    assert reads_then == [r.index + 1 for r in results]                 # each pose before the next frame is read
    assert [r.index for r in results] == list(range(FRAMES))
    assert np.array_equal([r.timestamp for r in results], dataset.timestamps)
    graph = live.session.tracker.graph          # the keyframes before the final BA: what the caller holds
    assert sorted(held) == [kf.frame for kf in graph.keyframes]
    assert all(np.array_equal(held[kf.frame], kf.pose) for kf in graph.keyframes)
    assert any(r.corrections for r in results) and all(np.isfinite(r.pose).all() for r in results)

    session = live.finish()
    assert session.result is not None and live.finish() is session and live.dropped == []
    ours = _tum_text(tmp_path, "trajectory.txt", session.result.timestamps, session.result.poses)
    assert ours == (offline / "trajectory.txt").read_text()
    keyframes = _tum_text(tmp_path, "keyframes.txt", dataset.timestamps[session.result.keyframe_indices],
                          session.result.keyframe_poses)
    assert keyframes == (offline / "keyframes.txt").read_text()
    with pytest.raises(RuntimeError, match="finish"):
        next(iter(live))


def test_a_frame_made_a_keyframe_after_the_fact_comes_back_as_a_correction(scene):
    """`tracking.keyframe_before_loss`: a frame the flow from the last keyframe loses makes the frame before it,
    already reported as a non-keyframe, the new keyframe (here every keyframe after the first one)."""
    cfg = load_config("synthetic", [*TRACKING_ONLY, "tracking.keyframe_before_loss=true",
                                    "tracking.motion_threshold=4.0"])
    live = fgslam.stream(cfg, open_dataset(scene))
    results, _, held = _consume(live, lambda: 0)
    graph = live.session.tracker.graph
    promoted = [kf.frame for kf in graph.keyframes if not results[kf.frame].is_keyframe]
    assert len(promoted) >= 3 and all(kf in results[kf + 1].corrections for kf in promoted)
    assert sorted(held) == [kf.frame for kf in graph.keyframes]
    assert all(np.array_equal(held[kf.frame], kf.pose) for kf in graph.keyframes)


@pytest.mark.slow
def test_the_full_pipeline_streamed_ends_as_fgslam_runs(tmp_path):
    """Mapping on (it never feeds back into tracking: the default test leaves it off for speed)."""
    short = generate(tmp_path / "scene", frames=20, size=(128, 96), seed=4)
    out = tmp_path / "run"
    assert main(["run", "--config", "synthetic", "--data", str(short), "--out", str(out), "-q",
                 *SEQUENTIAL, *TINY_MAP]) == 0
    live = fgslam.stream(load_config("synthetic", SEQUENTIAL + TINY_MAP), open_dataset(short))
    assert len(list(live)) == 20
    session = live.finish()
    assert session.mapper.num_gaussians > 0
    ours = _tum_text(tmp_path, "trajectory.txt", session.result.timestamps, session.result.poses)
    assert ours == (out / "trajectory.txt").read_text()


def test_a_loop_left_early_goes_on_where_it_stopped_and_finish_closes_the_source(scene):
    dataset = open_dataset(scene)
    counter, closed = [], []

    def pairs():
        try:
            yield from counting_pairs(dataset, counter)
        finally:
            closed.append(True)

    live = fgslam.stream(load_config("synthetic", TRACKING_ONLY), pairs(), camera=dataset.camera)
    for result in live:
        if result.index == 7:
            break
    resumed = []
    for result in live:
        resumed.append(result.index)
        if result.index == 11:
            break
    assert resumed == [8, 9, 10, 11] and len(counter) == 12 and not closed
    session = live.finish()
    assert closed and len(counter) == 12
    assert np.array_equal(session.result.timestamps, dataset.timestamps[:12])


def test_a_video_capture_is_a_live_source(scene, tmp_path):
    """What a camera or a stream gives (cv2.VideoCapture), here from a file: stamped as the frames arrive."""
    dataset = open_dataset(scene)
    video = tmp_path / "scene.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (128, 96))
    for path in dataset._rgb_paths[:16]:
        writer.write(cv2.imread(str(path)))
    writer.release()
    capture = cv2.VideoCapture(str(video))
    live = fgslam.stream(load_config("synthetic", TRACKING_ONLY), capture, camera=list(dataset.camera.intrinsics))
    results = list(live)
    session = live.finish()
    assert [r.index for r in results] == list(range(16)) and not capture.isOpened()
    stamps = np.array([r.timestamp for r in results])
    assert stamps[0] >= 0 and np.all(np.diff(stamps) > 0)
    assert np.array_equal(session.result.timestamps, stamps) and len(session.result.keyframe_indices) >= 3


# ------------------------------------------------------------------------------------------------- realtime


class TrackingTakes:
    """A clock on which each request for a frame comes `seconds` after the one before: tracking that takes
    `seconds` a frame, deterministic and without waiting."""

    def __init__(self, seconds: float):
        self.t, self.seconds = 100.0, seconds

    def now(self) -> float:
        self.t += self.seconds
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def test_realtime_at_30hz_drops_what_tracking_falls_behind_and_keeps_the_ate(scene, offline, tmp_path):
    out = tmp_path / "realtime"
    cfg = load_config("synthetic", [*SEQUENTIAL, f"data.path={scene}", f"out={out}", "pipeline.realtime=true"])
    run(cfg, tracking_only=True, progress=False, clock=TrackingTakes(0.067))    # two frame periods a frame, about
    metrics, info = _metrics(out)
    assert info["dropped_frames"] == list(range(1, FRAMES - 1, 2)) and info["frames_dropped"] == FRAMES // 2 - 1
    assert info["frames_processed"] + info["frames_dropped"] == info["frames_total"] == FRAMES
    stamps, _ = read_tum_trajectory(out / "trajectory.txt")
    kept = np.delete(open_dataset(scene).timestamps, info["dropped_frames"])
    assert np.allclose(stamps, kept, atol=1e-6, rtol=0) and metrics["num_frames"] == len(kept)
    assert "realtime: 29 of 60 frames dropped" in (out / "run.log").read_text()
    offline_ate = _metrics(offline)[0]["ate_rmse_m"]
    assert metrics["ate_rmse_m"] == pytest.approx(offline_ate, rel=0.2)   # scored on the frames tracked


def test_fgslam_run_realtime_on_the_wall_clock_reports_what_it_dropped(scene, offline, tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--config", "synthetic", "--data", str(scene), "--out", str(out), "--tracking-only",
                 "--realtime", "-q", *SEQUENTIAL]) == 0
    metrics, info = _metrics(out)
    assert info["frames_dropped"] == len(info["dropped_frames"])
    assert info["frames_processed"] + info["frames_dropped"] == FRAMES == metrics["num_frames"] + len(
        info["dropped_frames"])
    stamps, _ = read_tum_trajectory(out / "trajectory.txt")
    kept = np.delete(open_dataset(scene).timestamps, info["dropped_frames"])
    assert np.allclose(stamps, kept, atol=1e-6, rtol=0) and FRAMES - 1 not in info["dropped_frames"]
    assert metrics["ate_rmse_m"] < metrics["ate_static_m"]


def test_a_source_at_3hz_in_realtime_drops_nothing(scene, offline, tmp_path):
    """On the wall clock: 12 frames delivered a third of a second apart, each tracked well within that (after
    `offline`, so numba's kernels are compiled already)."""
    dataset = open_dataset(scene, frames="0:12")
    start = time.monotonic()

    def frame(i):
        return float(dataset.timestamps[i]), read_rgb(dataset._rgb_paths[i])

    def three_hz():
        """Frame 0 at once (the stream reads it to learn the image size), then one every third of a second."""
        yield frame(0)
        due = time.monotonic()          # frame 1 is asked for once the run is set up and reading
        for i in range(1, len(dataset)):
            due += 1 / 3
            time.sleep(max(0.0, due - time.monotonic()))
            yield frame(i)

    cfg = load_config("synthetic", [*TRACKING_ONLY, "pipeline.realtime=true"])
    live = fgslam.stream(cfg, three_hz(), camera=dataset.camera)
    results = list(live)
    session = live.finish()
    assert live.dropped == [] and [r.index for r in results] == list(range(12))
    assert time.monotonic() - start >= 11 / 3
    reference = fgslam.stream(load_config("synthetic", TRACKING_ONLY), dataset).run().result
    ours = _tum_text(tmp_path, "live.txt", session.result.timestamps, session.result.poses)
    assert ours == _tum_text(tmp_path, "offline.txt", reference.timestamps, reference.poses)
    burst = fgslam.stream(cfg, [frame(i) for i in range(12)], camera=dataset.camera)     # all 12 at once
    taken = [r.index for r in burst]
    assert taken[-1] == 11 and len(burst.dropped) >= 9 and sorted(taken + burst.dropped) == list(range(12))


class Stamps:
    """A dataset of timestamps only: frame i is i."""

    path = "stamps"

    def __init__(self, timestamps):
        self.timestamps = np.asarray(timestamps, dtype=np.float64)

    def __len__(self):
        return len(self.timestamps)

    def __getitem__(self, index):
        return index


def test_played_takes_the_newest_frame_arrived_and_waits_for_the_next():
    dropped = []
    assert list(played(Stamps(np.arange(10) / 30), dropped, TrackingTakes(0.11))) == [0, 3, 6, 9]
    assert dropped == [1, 2, 4, 5, 7, 8]
    clock, dropped = TrackingTakes(0.01), []
    assert list(played(Stamps(np.arange(5) / 30), dropped, clock)) == [0, 1, 2, 3, 4] and dropped == []
    assert clock.t == pytest.approx(100.02 + 4 / 30)     # it waited for each frame, no longer
    with pytest.raises(DatasetError, match=r"stamps: .*frame 2 \(0.050000\) comes before frame 1"):
        played(Stamps([0.0, 0.1, 0.05]), [], TrackingTakes(0.1))


def test_newest_only_drops_what_comes_while_the_caller_is_busy():
    dropped = []
    items = NewestOnly(((i, f"frame {i}") for i in range(6)), dropped)
    time.sleep(0.5)                                   # all six arrive meanwhile: only the newest is taken
    assert list(items) == [(5, "frame 5")] and dropped == [0, 1, 2, 3, 4]

    def failing():
        yield 0, "frame 0"
        raise OSError("the stream broke")

    items = NewestOnly(failing(), [])
    with pytest.raises(OSError, match="the stream broke"):
        while True:
            next(items)


# ------------------------------------------------------------------------------------------------ bad input


def _pairs(n=3, image=None, stamps=None):
    image = np.zeros((96, 128, 3), np.uint8) if image is None else image
    return [(t, image) for t in (stamps or [i / 30 for i in range(n)])]


CAMERA = [100.0, 100.0, 63.5, 47.5]
BAD = [  # (source, stream options, config overrides, error, what the message names)
    (lambda: _pairs(), {}, [], DatasetError, "needs its camera"),
    (lambda: _pairs(), {"camera": "auto"}, [], DatasetError, "needs its camera"),
    (lambda: _pairs(), {"camera": [100.0, 0.0, 63.5, 47.5]}, [], DatasetError, "focal lengths must be positive"),
    (lambda: _pairs(), {"camera": Camera(100, 100, 31.5, 23.5, 64, 48)}, [], DatasetError,
     "camera is 64x48 but frames are 128x96"),
    (lambda: _pairs(image=np.zeros((96, 128, 3), np.float32)), {"camera": CAMERA}, [], DatasetError,
     "frame 0: expected an RGB uint8 image of shape (96, 128, 3), got float32"),
    (lambda: _pairs(stamps=[0.0, 0.2, 0.1]), {"camera": CAMERA}, [], DatasetError,
     "frame 2 has timestamp 0.100000, not after the previous frame's 0.200000"),
    (lambda: [np.zeros((96, 128, 3), np.uint8)] * 3, {"camera": CAMERA}, [], DatasetError,
     "frame 0: expected a (timestamp, image) pair"),
    (lambda: [(0.0, np.zeros((96, 128, 3), np.uint8)), ("soon", np.zeros((96, 128, 3), np.uint8))],
     {"camera": CAMERA}, [], DatasetError, "frames: frame 1: expected a (timestamp in seconds, image) pair"),
    (lambda: _pairs(stamps=[float("nan")]), {"camera": CAMERA}, [], DatasetError, "timestamp nan is not finite"),
    (lambda: iter(()), {"camera": CAMERA}, [], DatasetError, "delivered no frame"),
    (lambda: 2.5, {"camera": CAMERA}, [], DatasetError, "expected a Dataset, a device index, a stream URL"),
    (lambda: str(CONFIG_DIR / "base.yaml"), {"camera": CAMERA}, [], DatasetError, "fgslam.data.open_dataset"),
    (lambda: 99, {"camera": CAMERA}, [], DatasetError, "camera 99: cannot open"),
    (lambda: _pairs(), {"camera": CAMERA}, ["tracking.source=gt"], ConfigError, "tracking.source: needs the whole"),
    (lambda: _pairs(), {"camera": CAMERA}, ["graph.plugins=[sparse_depth]"], ConfigError, "graph.plugins: needs"),
]


@pytest.mark.parametrize("source, options, overrides, error, message", BAD, ids=[case[-1] for case in BAD])
def test_a_bad_live_source_is_named(source, options, overrides, error, message):
    with pytest.raises(error) as raised:
        list(fgslam.stream(load_config("synthetic", [*TRACKING_ONLY, *overrides]), source(), **options))
    assert message in str(raised.value) and "\n" not in str(raised.value)
