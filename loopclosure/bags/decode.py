"""ROS messages as arrays: images as OpenCV reads them, point clouds, camera intrinsics, stamps.

The messages may come from a bag (``rosbags``) or from a live node (``rospy``, ``rclpy``): only the
fields they share are read, and ``data`` may be bytes, an array or a list.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CLOUD_TYPES = ("sensor_msgs/msg/PointCloud2",)
INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
# raw encodings read here; each becomes uint8 grey or BGR, as read_image gives an image file
IMAGE_ENCODINGS = ("mono8", "mono16", "bgr8", "rgb8", "bgra8", "rgba8", "bayer_rggb8", "bayer_bggr8",
                   "bayer_gbrg8", "bayer_grbg8", "bayer_rggb16", "bayer_bggr16", "bayer_gbrg16", "bayer_grbg16")
# PointCloud2 field datatypes: FLOAT32 = 7, FLOAT64 = 8
_FLOAT_FIELDS = {7: np.float32, 8: np.float64}


def _stamp(msg) -> tuple[int, int]:
    stamp = msg.header.stamp
    if hasattr(stamp, "sec"):  # rosbags and ROS 2
        return int(stamp.sec), int(stamp.nanosec)
    return int(stamp.secs), int(stamp.nsecs)  # rospy


def stamp_seconds(msg) -> float:
    """The header stamp of a message, in seconds."""
    sec, nsec = _stamp(msg)
    return sec + nsec * 1e-9


def stamp_nanoseconds(msg) -> int:
    sec, nsec = _stamp(msg)
    return sec * 1_000_000_000 + nsec


def _bytes(data) -> np.ndarray:
    """A message's ``data`` as a flat uint8 array, without a copy where it is a buffer."""
    try:
        return np.frombuffer(memoryview(data), dtype=np.uint8)
    except TypeError:  # a list of ints
        return np.asarray(data, dtype=np.uint8)


def image(msg, where: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` as uint8 grey or BGR; ``where`` names it in errors."""
    import cv2

    from ..io import to_uint8

    if hasattr(msg, "format"):  # CompressedImage: JPEG or PNG bytes
        data = _bytes(msg.data)
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if decoded is None or decoded.size == 0:
            raise InputError(f"{where}: compressed image ({msg.format or 'no format given'}) is not a "
                             "readable JPEG or PNG")
        return to_uint8(decoded)
    encoding = msg.encoding.lower()
    if encoding not in IMAGE_ENCODINGS:
        raise InputError(f"{where}: unsupported image encoding {msg.encoding!r} (supported: "
                         f"{', '.join(IMAGE_ENCODINGS[:6])}, bayer_*8 and bayer_*16)")
    from types import SimpleNamespace

    from rosbags.image import ImageError, image_to_cvimage

    data = _bytes(msg.data)
    expected = msg.height * msg.step
    if msg.step < msg.width or data.size < expected:
        raise InputError(f"{where}: {msg.encoding} image of {msg.width}x{msg.height} with step {msg.step} "
                         f"has {data.size} bytes, expected {expected}")
    row = msg.width * _bytes_per_pixel(encoding)
    if msg.step != row:  # rows padded: drop the padding first
        data = np.ascontiguousarray(data[:expected].reshape(msg.height, msg.step)[:, :row]).ravel()
    msg = SimpleNamespace(height=msg.height, width=msg.width, encoding=msg.encoding, step=row,
                          is_bigendian=bool(msg.is_bigendian), data=data[: msg.height * row])
    try:
        if encoding.startswith("bayer_"):
            out = image_to_cvimage(msg, "bgr16" if encoding.endswith("16") else "bgr8")
        elif encoding in ("rgb8", "rgba8"):
            out = image_to_cvimage(msg, encoding.replace("rgb", "bgr"))
        else:
            out = image_to_cvimage(msg)
    except (ImageError, ValueError, TypeError) as exc:
        raise InputError(f"{where}: {msg.encoding} image unreadable ({exc})") from None
    return to_uint8(np.ascontiguousarray(out))


def _bytes_per_pixel(encoding: str) -> int:
    depth = 2 if encoding.endswith("16") else 1
    channels = 4 if encoding.endswith(("a8", "a16")) else 3 if encoding[:3] in ("bgr", "rgb") else 1
    return depth * channels


def camera_matrix(msg) -> np.ndarray | None:
    """The 3x3 intrinsics ``K`` of a ``sensor_msgs/CameraInfo``, or None where it is all zeros (uncalibrated)."""
    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(3, 3)
    return None if not np.any(K) or K[0, 0] <= 0 or K[1, 1] <= 0 else K


# Per-point time fields of the common drivers (Velodyne: time, Ouster: t, Hesai/Livox: timestamp)
POINT_TIME_FIELDS = ("time", "t", "timestamp")


def has_point_times(msg) -> bool:
    """Whether a ``PointCloud2`` stamps each point: a raw scan from a spinning sensor, not yet deskewed."""
    return any(f.name in POINT_TIME_FIELDS for f in msg.fields)


def point_cloud(msg, where: str) -> np.ndarray:
    """The ``x, y, z`` (and ``intensity`` where present, else 0) of a ``PointCloud2`` as N x 4 float64;
    points with a non-finite coordinate are dropped."""
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise InputError(f"{where}: point cloud without field {', '.join(missing)} "
                         f"(has: {', '.join(fields) or 'none'})")
    names = ["x", "y", "z"] + (["intensity"] if "intensity" in fields else [])
    for name in names:
        if fields[name].datatype not in _FLOAT_FIELDS:
            raise InputError(f"{where}: point field {name!r} has datatype {fields[name].datatype}; "
                             "x, y, z and intensity must be float32 (7) or float64 (8)")
    count = msg.width * msg.height
    data = _bytes(msg.data)
    if msg.point_step <= 0 or data.size < count * msg.point_step:
        raise InputError(f"{where}: point cloud of {count} points of {msg.point_step} bytes has only "
                         f"{data.size} bytes")
    order = ">" if msg.is_bigendian else "<"
    dtype = np.dtype({"names": names, "offsets": [fields[n].offset for n in names],
                      "formats": [np.dtype(_FLOAT_FIELDS[fields[n].datatype]).newbyteorder(order) for n in names],
                      "itemsize": msg.point_step})
    if msg.height > 1 and msg.row_step != msg.width * msg.point_step:  # rows padded
        rows = data[: msg.height * msg.row_step].reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
        data = np.ascontiguousarray(rows).ravel()
    points = np.frombuffer(data[: count * msg.point_step].tobytes(), dtype=dtype, count=count)
    out = np.zeros((count, 4), dtype=np.float64)
    for k, name in enumerate(names):
        out[:, k] = points[name]
    return out[np.all(np.isfinite(out[:, :3]), axis=1)]
