"""Messages read from bags: every image encoding, compressed images, point clouds, camera info; and the
one-line errors for what cannot be read."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bag_helpers import stamp_ns, write_image_bag
from loopclosure.bags import decode
from loopclosure.bags.encode import Messages
from loopclosure.errors import InputError


@pytest.fixture(scope="module", params=["ros1", "ros2"])
def messages(request):
    from rosbags.typesys import Stores, get_typestore

    ros1 = request.param == "ros1"
    return Messages(get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY), ros1)


def colour_image(h: int = 12, w: int = 16) -> np.ndarray:
    rng = np.random.default_rng(5)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_raw_encodings_read_as_opencv_grey_or_bgr(messages):
    bgr = colour_image()
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    bgra = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
    cases = {
        "mono8": (grey, grey),
        "mono16": (grey.astype(np.uint16) * 257, grey),  # the high byte, as read_image reads a 16-bit PNG
        "bgr8": (bgr, bgr),
        "rgb8": (bgr[:, :, ::-1], bgr),
        "bgra8": (bgra, bgr),
        "rgba8": (cv2.cvtColor(bgr, cv2.COLOR_BGR2RGBA), bgr),
    }
    for encoding, (pixels, expected) in cases.items():
        msg = messages.image(stamp_ns(0), "camera", np.ascontiguousarray(pixels), encoding)
        np.testing.assert_array_equal(decode.image(msg, encoding), expected, err_msg=encoding)


@pytest.mark.parametrize("encoding, code", [("bayer_rggb8", cv2.COLOR_BayerBG2BGR), ("bayer_bggr8", cv2.COLOR_BayerRG2BGR),
                                            ("bayer_gbrg8", cv2.COLOR_BayerGR2BGR), ("bayer_grbg8", cv2.COLOR_BayerGB2BGR)])
def test_bayer_images_are_demosaiced(messages, encoding, code):
    raw = colour_image(16, 16)[:, :, 0]
    msg = messages.image(stamp_ns(0), "camera", raw, encoding)
    np.testing.assert_array_equal(decode.image(msg, encoding), cv2.cvtColor(raw, code))


def test_padded_rows_are_read_without_their_padding(messages):
    grey = colour_image()[:, :, 1]
    msg = messages.image(stamp_ns(0), "camera", grey)
    padded = np.zeros((grey.shape[0], grey.shape[1] + 8), np.uint8)
    padded[:, : grey.shape[1]] = grey
    msg.step, msg.data = padded.shape[1], padded.ravel()
    np.testing.assert_array_equal(decode.image(msg, "padded"), grey)


def test_compressed_png_and_jpeg(messages):
    bgr = colour_image(32, 48)
    png = messages.compressed_image(stamp_ns(0), "camera", bgr, "png")
    np.testing.assert_array_equal(decode.image(png, "png"), bgr)
    jpeg = messages.compressed_image(stamp_ns(0), "camera", bgr, "jpeg")
    ok, buf = cv2.imencode(".jpg", bgr)
    np.testing.assert_array_equal(decode.image(jpeg, "jpeg"), cv2.imdecode(buf, cv2.IMREAD_UNCHANGED))


def test_unreadable_images_are_one_line_errors(messages):
    msg = messages.image(stamp_ns(0), "camera", np.zeros((4, 4), np.float32).view(np.uint8).reshape(4, 16), "32FC1")
    with pytest.raises(InputError, match="unsupported image encoding '32FC1'") as info:
        decode.image(msg, "/cam message 3")
    assert "/cam message 3" in str(info.value) and "\n" not in str(info.value)
    short = messages.image(stamp_ns(0), "camera", np.zeros((4, 4), np.uint8))
    short.data = short.data[:10]
    with pytest.raises(InputError, match="has 10 bytes, expected 16"):
        decode.image(short, "short")
    broken = messages.compressed_image(stamp_ns(0), "camera", np.zeros((4, 4), np.uint8))
    broken.data = np.frombuffer(b"not an image", np.uint8)
    with pytest.raises(InputError, match="not a readable JPEG or PNG"):
        decode.image(broken, "broken")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("columns", [3, 4])
def test_point_clouds(messages, dtype, columns):
    rng = np.random.default_rng(1)
    points = rng.normal(0, 10, (50, columns)).astype(dtype)
    points[7, 1] = np.nan  # a point without a return
    msg = messages.point_cloud(stamp_ns(0), "velodyne", points, dtype)
    out = decode.point_cloud(msg, "cloud")
    keep = np.ones(50, bool)
    keep[7] = False
    expected = np.zeros((49, 4))
    expected[:, :columns] = points[keep]
    np.testing.assert_array_equal(out, expected)


def test_point_cloud_without_z_or_with_integer_coordinates(messages):
    msg = messages.point_cloud(stamp_ns(0), "velodyne", np.zeros((5, 3), np.float32))
    msg.fields = msg.fields[:2]
    with pytest.raises(InputError, match="without field z"):
        decode.point_cloud(msg, "cloud")
    msg = messages.point_cloud(stamp_ns(0), "velodyne", np.zeros((5, 3), np.float32))
    msg.fields[0].datatype = 5  # INT32
    with pytest.raises(InputError, match="'x' has datatype 5"):
        decode.point_cloud(msg, "cloud")


def test_camera_info(messages):
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    np.testing.assert_array_equal(decode.camera_matrix(messages.camera_info(0, "camera", K, 640, 480)), K)
    assert decode.camera_matrix(messages.camera_info(0, "camera", np.zeros((3, 3)), 640, 480)) is None


def test_a_missing_topic_lists_the_bags_topics(tmp_path):
    from loopclosure.datasets import open_source

    bag = write_image_bag(tmp_path / "one.bag", [np.zeros((8, 8), np.uint8)], [stamp_ns(0)])
    with pytest.raises(InputError) as info:
        open_source(f"bag:{bag}?image=/camera/rgb")
    message = str(info.value)
    assert "no topic '/camera/rgb'" in message and "/camera/image_raw (sensor_msgs/msg/Image)" in message
    with pytest.raises(InputError, match="name the camera topic.*/camera/image_raw"):
        open_source(f"bag:{bag}")
    with pytest.raises(InputError, match="no such bag"):
        open_source(f"bag:{tmp_path / 'none.bag'}?image=/x")
    with pytest.raises(InputError, match="carries sensor_msgs/msg/Image, not sensor_msgs/msg/CameraInfo"):
        open_source(f"bag:{bag}?image=/camera/image_raw&info=/camera/image_raw")


def test_the_command_line_says_what_is_wrong_in_one_line(tmp_path, capsys):
    from loopclosure.cli import main

    bag = write_image_bag(tmp_path / "one.mcap", [np.zeros((8, 8), np.uint8)], [stamp_ns(0)])
    with pytest.raises(SystemExit) as exit_info:
        main(["run", f"bag:{bag}?image=/nope", "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no topic '/nope'" in err and "/camera/image_raw" in err
