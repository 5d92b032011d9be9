"""ROS bags: the frames of a synthetic scene written into a ROS 2 and a ROS 1 bag with rosbags' own writers
(raw rgb8 / bgr8 / mono8 images, PNG CompressedImages, a CameraInfo beside them) read back as the scene's
frames, timestamps and intrinsics, and a run on them tracks as one on a folder of the scene's frames."""
from pathlib import Path

import cv2
import numpy as np
import pytest
from reader_runs import track, write_folder

from fgslam.data import DatasetError, detect_kind, open_dataset, read_ahead

pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Ros1Writer  # noqa: E402
from rosbags.rosbag2 import Writer as Ros2Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from fgslam.data.rosbag import open_bag  # noqa: E402
from fgslam.data.synth import generate  # noqa: E402

SIZE = (64, 48)
START_NS = 1_700_000_000_123_456_789         # header stamps: the scene's timestamps from here
DISTORTION = [0.01, -0.02, 0.001, 0.0005, 0.0]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("bag") / "scene", frames=5, size=SIZE, seed=4)


def write_bag(path: Path, scene: Path, ros2: bool, encoding: str = "rgb8", compressed: bool = False,
              distortion=DISTORTION) -> Path:
    """The scene's frames on /cam/image_raw (or /cam/image_raw/compressed as PNG), recorded 5 ms after their header
    stamps, a CameraInfo with its camera.yaml on /cam/camera_info, and an unrelated topic."""
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types = store.types
    header_fields = types["std_msgs/msg/Header"].__dataclass_fields__
    reference = open_dataset(scene, size=None)
    camera = reference.native_camera

    def header(stamp: int):
        extra = {} if "seq" not in header_fields else {"seq": 0}
        time = types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return types["std_msgs/msg/Header"](stamp=time, frame_id="cam", **extra)

    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    info_type, string_type = "sensor_msgs/msg/CameraInfo", "std_msgs/msg/String"
    serialize = store.serialize_cdr if ros2 else store.serialize_ros1
    K = [camera.fx, 0, camera.cx, 0, camera.fy, camera.cy, 0, 0, 1]
    calibration = {"distortion_model": "plumb_bob", "binning_x": 0, "binning_y": 0,
                   "roi": types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                   do_rectify=False)}
    names = ("d", "k", "r", "p") if ros2 else ("D", "K", "R", "P")
    values = (np.array(distortion, float), np.array(K, float), np.eye(3).ravel(),
              np.array([*K[:3], 0, *K[3:6], 0, *K[6:], 0], float))
    calibration.update(zip(names, values))
    writer = Ros2Writer(path, version=9) if ros2 else Ros1Writer(path)
    with writer:
        topic = "/cam/image_raw/compressed" if compressed else "/cam/image_raw"
        images = writer.add_connection(topic, image_type, typestore=store)
        info = writer.add_connection("/cam/camera_info", info_type, typestore=store)
        chatter = writer.add_connection("/chatter", string_type, typestore=store)
        for frame in reference:
            stamp = START_NS + int(round(frame.timestamp * 1e9))
            rgb = np.round(frame.image * 255).astype(np.uint8)
            if compressed:
                data = np.frombuffer(cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1], np.uint8)
                msg = types[image_type](header=header(stamp), format="png", data=data)
            else:
                pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1]}[encoding]
                step = camera.width * pixels.shape[2] + 4                   # rows padded, as some drivers do
                padded = np.zeros((camera.height, step), np.uint8)
                padded[:, : step - 4] = pixels.reshape(camera.height, -1)
                msg = types[image_type](header=header(stamp), height=camera.height, width=camera.width,
                                        encoding=encoding, is_bigendian=0, step=step, data=padded.ravel())
            writer.write(images, stamp + 5_000_000, serialize(msg, image_type))
            writer.write(info, stamp + 5_000_000, serialize(
                types[info_type](header=header(stamp), height=camera.height, width=camera.width, **calibration),
                info_type))
            writer.write(chatter, stamp + 6_000_000, serialize(types[string_type](data="hello"), string_type))
    return path


def assert_reads_as_the_scene(ds, scene: Path, grey: bool = False) -> None:
    reference = open_dataset(scene, size=None, distortion=DISTORTION)
    assert ds.kind == "rosbag" and len(ds) == len(reference)
    assert ds.native_camera == reference.native_camera and ds.camera == reference.camera
    np.testing.assert_allclose(ds.distortion.coefficients, DISTORTION)
    np.testing.assert_allclose(ds.timestamps - START_NS * 1e-9, reference.timestamps, atol=1e-6)
    assert np.all(np.diff(ds.timestamps) > 0)
    for frame, expected in zip(read_ahead(ds, [3, 1, 4, 0, 2]), [reference[i] for i in (3, 1, 4, 0, 2)]):
        want = expected.image
        if grey:
            want = np.repeat(want[..., :1], 3, axis=2)
        np.testing.assert_array_equal(frame.image, want)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_a_ros2_bag_reads_as_the_scene(scene, tmp_path, encoding):
    bag = write_bag(tmp_path / "run", scene, ros2=True, encoding=encoding)
    assert detect_kind(bag) == "rosbag"
    assert_reads_as_the_scene(open_dataset(bag, size=None), scene, grey=encoding == "mono8")
    db3 = next(bag.glob("*.db3"))                                 # the storage file alone reads the same
    assert detect_kind(db3) == "rosbag"
    assert_reads_as_the_scene(open_dataset(db3, size=None, topic="/cam/image_raw"), scene, grey=encoding == "mono8")


@pytest.mark.parametrize("compressed", [False, True])
def test_a_ros1_bag_reads_as_the_scene(scene, tmp_path, compressed):
    bag = write_bag(tmp_path / "run.bag", scene, ros2=False, encoding="bgr8", compressed=compressed)
    ds = open_dataset(bag, size=None)
    assert ds.name == ("run-cam-image_raw-compressed" if compressed else "run-cam-image_raw")
    assert_reads_as_the_scene(ds, scene)


def test_a_compressed_ros2_topic_finds_its_camera_info_and_a_given_one_wins(scene, tmp_path):
    bag = write_bag(tmp_path / "run", scene, ros2=True, compressed=True)
    assert_reads_as_the_scene(open_dataset(bag, size=None, topic="/cam/image_raw/compressed"), scene)
    with pytest.raises(DatasetError, match="no topic /cam/info .data.camera_info_topic."):
        open_dataset(bag, camera_info_topic="/cam/info")
    guessed = open_dataset(bag, size=None, intrinsics="auto")
    assert guessed.native_camera.estimated


@pytest.mark.parametrize("options, message", [
    ({"topic": "/camera/image_raw"}, "no topic /camera/image_raw (data.topic); image topics: /cam/image_raw"),
    ({"topic": "/chatter"}, "data.topic /chatter is std_msgs/msg/String"),
    ({"topic": "image_raw"}, "data.topic='image_raw': expected a topic name"),
])
def test_bad_bag_input_names_the_bag_and_topic(scene, tmp_path, options, message):
    bag = write_bag(tmp_path / "run.bag", scene, ros2=False)
    with pytest.raises(DatasetError) as error:
        open_dataset(bag, **options)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_bag_of_several_image_topics_needs_data_topic(scene, tmp_path):
    bag = write_bag(tmp_path / "run", scene, ros2=True)
    store = get_typestore(Stores.ROS2_HUMBLE)
    other = tmp_path / "two"
    with Ros2Writer(other, version=9) as writer, open_bag(bag) as reader:     # the same frames on two image topics
        connection = next(c for c in reader.connections if c.topic == "/cam/image_raw")
        targets = [writer.add_connection(t, connection.msgtype, typestore=store) for t in ("/a", "/b")]
        for _, recorded, raw in reader.messages([connection]):
            for target in targets:
                writer.write(target, recorded, raw)
    with pytest.raises(DatasetError, match="2 image topics .*/a, /b.*; set data.topic"):
        open_dataset(other)
    assert len(open_dataset(other, topic="/b", intrinsics="auto")) == 5


def test_ros2_and_ros1_bags_track_as_the_folder_of_their_frames(tmp_path):
    """`fgslam run --tracking-only` on a ROS 2 bag (raw rgb8) and a ROS 1 bag (PNG CompressedImages) of a scene,
    and on a folder of the scene's frames: the same poses, row by row (the timestamps differ: the bags' are the
    header stamps, a folder's its frame numbers)."""
    scene = generate(tmp_path / "scene", frames=20, size=(128, 96), seed=4)
    folder = write_folder(open_dataset(scene, size=None), tmp_path / "folder")
    _, expected = track(folder, tmp_path / "folder-run")
    assert len(expected) == 20
    for name, options in (("ros2", {"ros2": True}), ("ros1.bag", {"ros2": False, "compressed": True})):
        bag = write_bag(tmp_path / name, scene, encoding="rgb8", distortion=[0.0] * 5, **options)
        times, poses = track(bag, tmp_path / f"{name}-run")
        np.testing.assert_allclose(times - START_NS * 1e-9, np.arange(20) / 30, atol=1e-6)
        np.testing.assert_allclose(poses, expected, rtol=0, atol=1e-6)
