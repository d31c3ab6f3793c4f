"""Bags written with rosbags for the tests: frames of a generated drive or of image files, in each format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from loopclosure.bags.writer import BagWriter

NS = 1_000_000_000


def stamp_ns(t: float, epoch_s: int = 1_600_000_000) -> int:
    return epoch_s * NS + int(round(t * 1e9))


def seconds(ns: int) -> float:
    """A stamp in seconds as ``bag:`` reads it (whole seconds plus nanoseconds)."""
    return ns // NS + (ns % NS) * 1e-9


def write_image_bag(path: Path, images, stamps_ns, topic: str = "/camera/image_raw", compressed: str | None = None,
                    K: np.ndarray | None = None, encoding: str | None = None) -> Path:
    """One image message per frame (raw, or ``compressed`` "png"/"jpeg"; ``images`` may also be encoded
    file bytes, written as they are), with a CameraInfo per frame where ``K`` is given."""
    with BagWriter(path) as bag:
        m = bag.messages
        for image, ns in zip(images, stamps_ns):
            if isinstance(image, bytes):
                msg = m.t["sensor_msgs/msg/CompressedImage"](header=m.header(ns, "camera"), format="jpeg",
                                                            data=np.frombuffer(image, np.uint8))
            elif compressed:
                msg = m.compressed_image(ns, "camera", image, compressed)
            else:
                msg = m.image(ns, "camera", image, encoding)
            bag.write(topic, msg, ns)
            if K is not None:
                h, w = (image.shape[:2] if not isinstance(image, bytes) else (0, 0))
                bag.write("/camera/camera_info", m.camera_info(ns, "camera", K, w, h), ns)
    return path


def write_times(folder: Path, stamps_ns) -> None:
    (folder / "times.txt").write_text("".join(f"{seconds(ns)!r}\n" for ns in stamps_ns))


def cli(*args: str) -> None:
    """``loopclosure ARGS`` in this process; fails the test on a non-zero exit."""
    from loopclosure.cli import main

    try:
        main(list(args))
    except SystemExit as exit_info:
        assert exit_info.code in (0, None), f"loopclosure {' '.join(args)} exited {exit_info.code}"
