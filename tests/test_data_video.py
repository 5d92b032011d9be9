"""Phone videos through PyAV: frames written with PyAV at irregular presentation timestamps and with the rotation
flag a phone writes (a display matrix in an MP4, a rotate tag in an MKV) read back at those timestamps and upright;
OpenCV, the fallback without PyAV, turns them upright the same way."""
import sys
from fractions import Fraction

import numpy as np
import pytest

from fgslam.data import DatasetError, open_dataset
from fgslam.data.video import OpenCVVideo

av = pytest.importorskip("av")
if "libx264" not in av.codecs_available:
    pytest.skip("this PyAV build has no H.264 encoder (libx264), which the phone videos are written with",
                allow_module_level=True)

WIDTH, HEIGHT = 64, 48                   # as stored: landscape; a phone held upright displays it 48 x 64
TIME_BASE = Fraction(1, 90000)           # Android's MP4 time base
PTS = [0, 2970, 6030, 9000, 14940, 17910, 21150, 23940]   # 33, 34, 33, 66 (a dropped frame), 33, 36, 31 ms
CAN_WRITE_MATRIX = hasattr(av.video.stream.VideoStream, "set_display_rotation")
needs_matrix_writer = pytest.mark.skipif(not CAN_WRITE_MATRIX, reason=f"PyAV {av.__version__} cannot write a "
                                         "display matrix (VideoStream.set_display_rotation came in 18.1)")


def pattern(n: int) -> np.ndarray:
    """An asymmetric frame: a white block at the top left, a red bar along the top, and a level that numbers it
    (2x2 blocks of one colour survive the 4:2:0 chroma)."""
    image = np.full((HEIGHT, WIDTH, 3), 40 + 20 * n, np.uint8)
    image[:8, :12] = 250
    image[:4, 16:] = (220, 30, 30)
    image[HEIGHT // 2:, WIDTH - 10:] = (30, 30, 200)
    return image


def write_video(path, pts=PTS, display_rotation=None, hflip=False, rotate_tag=None):
    """``display_rotation``: PyAV's counter-clockwise degrees of the display matrix (a phone's 90 degree flag is
    -90); ``rotate_tag``: the older metadata tag, clockwise degrees."""
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        stream.time_base = stream.codec_context.time_base = TIME_BASE
        stream.options = {"qp": "0"}                                     # lossless but for the 4:2:0 chroma
        if display_rotation is not None:
            stream.set_display_rotation(display_rotation, hflip=hflip)
        if rotate_tag is not None:
            stream.metadata["rotate"] = str(rotate_tag)
        for n, stamp in enumerate(pts):
            frame = av.VideoFrame.from_ndarray(pattern(n), format="rgb24")
            frame.pts, frame.time_base = stamp, TIME_BASE
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    return path


def open_upright(path, **options):
    return open_dataset(path, intrinsics=[50, 50, 23.5, 31.5], size=None, **options)


def assert_frame(image: np.ndarray, expected: np.ndarray) -> None:
    assert image.shape == expected.shape
    assert np.abs(image * 255.0 - expected).mean() < 4.0


@needs_matrix_writer
def test_a_phone_video_reads_at_its_timestamps_and_upright(tmp_path):
    video = write_video(tmp_path / "phone.mp4", display_rotation=-90)       # the phone's rotation flag of 90
    ds = open_upright(video)
    assert len(ds) == len(PTS) and (ds.native_camera.width, ds.native_camera.height) == (HEIGHT, WIDTH)
    np.testing.assert_allclose(ds.timestamps, np.asarray(PTS) / 90000, atol=1e-3, rtol=0)
    assert np.ptp(np.diff(ds.timestamps)) > 0.03                             # the variable frame rate is kept
    for n in (0, 5, 2, 7, 3, 4):                                             # seeks both ways, then reads on
        expected = np.rot90(pattern(n), k=-1)                                # a quarter turn clockwise
        assert_frame(ds[n].image, expected)
        assert np.abs(ds[n].image * 255.0 - np.rot90(pattern(n), k=1)).mean() > 15      # not the other way
    white = ds[0].image.min(axis=2) > 0.9
    assert white[:12, -8:].all() and white.sum() == 96          # the top-left block stands at the top right
    opencv = OpenCVVideo(video)                                  # OpenCV reads the display matrix itself
    assert np.abs(opencv.read(3).astype(float) - ds[3].image * 255.0).mean() < 2.0


@needs_matrix_writer
@pytest.mark.parametrize("degrees, hflip, upright", [
    (90, False, lambda image: np.rot90(image, k=1)),
    (180, False, lambda image: image[::-1, ::-1]),
    (0, True, lambda image: image[:, ::-1]),
    (-90, True, lambda image: np.rot90(image, k=-1)[:, ::-1]),
])
def test_every_display_matrix_a_camera_writes_turns_frames_upright(tmp_path, degrees, hflip, upright):
    ds = open_dataset(write_video(tmp_path / "clip.mp4", PTS[:2], degrees, hflip), intrinsics=[50, 50, 20, 20],
                      size=None)
    assert_frame(ds[1].image, upright(pattern(1)))


def test_a_rotate_tag_turns_frames_upright_like_the_display_matrix(tmp_path):
    ds = open_upright(write_video(tmp_path / "phone.mkv", rotate_tag=90))   # Matroska keeps the tag
    np.testing.assert_allclose(ds.timestamps, np.asarray(PTS) / 90000, atol=1e-3, rtol=0)
    assert_frame(ds[6].image, np.rot90(pattern(6), k=-1))


@needs_matrix_writer
def test_without_pyav_opencv_reads_the_video_at_its_nominal_rate(tmp_path, monkeypatch, caplog):
    video = write_video(tmp_path / "phone.mp4", display_rotation=-90)
    monkeypatch.setitem(sys.modules, "av", None)                              # `import av` fails
    with caplog.at_level("INFO", logger="fgslam"):
        ds = open_upright(video)
    assert "PyAV is not installed" in caplog.text and len(caplog.text.strip().splitlines()) == 1
    assert len(ds) == len(PTS) and np.ptp(np.diff(ds.timestamps)) < 1e-9        # uniform: the VFR is lost
    assert_frame(ds[4].image, np.rot90(pattern(4), k=-1))


def test_a_file_that_is_no_video_is_one_line_naming_it(tmp_path):
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42 not really a video")
    with pytest.raises(DatasetError) as error:
        open_dataset(broken)
    message = str(error.value)
    assert "\n" not in message and str(broken) in message and "cannot read video" in message
