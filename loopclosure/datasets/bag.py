"""ROS 1 and ROS 2 bags: ``bag:PATH?image=/camera/image_raw[&info=/camera/camera_info][&every=K]
[&start=S][&duration=D]``.

PATH is a ROS 1 ``.bag``, a ROS 2 bag folder, or one ``.db3`` or ``.mcap`` file. Frames are the
``sensor_msgs/Image`` or ``CompressedImage`` messages of ``image``, streamed one at a time; their
timestamps are the header stamps, and ``info`` (a ``sensor_msgs/CameraInfo`` topic) gives the
intrinsics. ``start`` and ``duration`` (seconds from the bag's first message) and ``every`` pick a part.
"""

from __future__ import annotations

from pathlib import Path

from ..bags import decode
from ..bags.frames import frame_rate, select
from ..bags.reader import BagReader
from ..errors import InputError
from ..types import Frame


class BagSource:
    def __init__(self, path: str | Path, image: str | None = None, info: str | None = None, every: int = 1,
                 start: float | None = None, duration: float | None = None, fps: float | None = None) -> None:
        self.bag = BagReader(path)
        self.path = self.bag.path
        if not image:
            raise InputError(f"bag:{self.path}: name the camera topic, bag:{self.path}?image=/TOPIC; the bag "
                             f"has: {self.bag.describe_topics()}")
        self.topic = image
        self.frames = select(self.bag, image, decode.IMAGE_TYPES, "image", every, start, duration, times=True)
        self.bag.warn_if_cut_short(f"{self.frames.count} frames of {image}")
        self.camera = None
        if info:
            message = self.bag.first(self.bag.connections(info, decode.INFO_TYPES, "info"))
            self.camera = None if message is None else decode.camera_matrix(message)
            if self.camera is None:
                raise InputError(f"{self.path}: {info} has no calibrated camera (K is empty)")
        self.name = self.path.stem
        self.fps = fps if fps is not None else frame_rate(self.frames.times_ns)

    def __len__(self) -> int:
        return self.frames.count

    def __getitem__(self, i: int) -> Frame:
        k = i * self.frames.every
        log_ns, msg = self.frames.message(i)
        stamp_ns = decode.stamp_nanoseconds(msg) or log_ns  # a zero stamp is unset: the bag time stands in
        stamp = stamp_ns // 1_000_000_000 + (stamp_ns % 1_000_000_000) * 1e-9
        where = f"{self.path}: {self.topic} message {k} (bag time {(log_ns - self.bag.start_ns) * 1e-9:.3f} s)"
        return Frame(index=i, image=decode.image(msg, where), name=f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}", timestamp=stamp,
                     camera=self.camera)

    def position(self, i: int) -> str:
        """Where in the bag frame ``i`` is, for a progress line."""
        return f"bag time {(int(self.frames.times_ns[i]) - self.bag.start_ns) * 1e-9:.1f} s"
