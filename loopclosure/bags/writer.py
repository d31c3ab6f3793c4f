"""Writing a bag of any of the three formats, chosen by the file name.

``name.bag`` is a ROS 1 bag (Noetic's message types); ``name.mcap`` and ``name.db3`` are the one
storage file of a ROS 2 bag (Jazzy's types, their definitions stored with them), which ROS 2 tools,
Foxglove and ``bag:`` read as they are; any other name is a ROS 2 bag folder (MCAP storage).
Connections are added as topics first appear. The bag is written beside its final name and
renamed when it is closed, so a bag at that name is always whole.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..errors import InputError
from .encode import Messages

FORMATS = ("bag", "mcap", "db3", "folder")


def bag_format(path: Path) -> str:
    suffix = Path(path).suffix.lower().lstrip(".")
    return suffix if suffix in ("bag", "mcap", "db3") else "folder"


def register_ros1_tf(store) -> None:
    """ROS 1's ``tf2_msgs/TFMessage`` (the type of /tf), which rosbags' Noetic store lacks."""
    from rosbags.typesys import get_types_from_msg

    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))


class BagWriter:
    def __init__(self, path: str | Path, compression: bool = False) -> None:
        self.path = Path(path)
        self.format = bag_format(self.path)
        if self.path.exists():
            raise InputError(f"{self.path}: already exists; choose another bag name or remove it")
        if not self.path.parent.is_dir():
            raise InputError(f"{self.path}: folder {self.path.parent} does not exist")
        from rosbags.typesys import Stores, get_typestore

        ros1 = self.format == "bag"
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
        if ros1:
            register_ros1_tf(self.store)
        self.messages = Messages(self.store, ros1)
        self._partial = self.path.with_name(f".{self.path.name}.partial")
        if self._partial.exists():
            shutil.rmtree(self._partial) if self._partial.is_dir() else self._partial.unlink()
        if ros1:
            from rosbags.rosbag1 import Writer

            self._writer = Writer(self._partial)
            if compression:
                self._writer.set_compression(Writer.CompressionFormat.LZ4)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.SQLITE3 if self.format == "db3" else StoragePlugin.MCAP
            self._partial.mkdir()  # the bag folder inside takes the final name (its storage file is named after it)
            self._writer = Writer(self._partial / self.path.stem, version=Writer.VERSION_LATEST,
                                  storage_plugin=plugin)
        self._writer.open()
        self._connections: dict[str, object] = {}

    def write(self, topic: str, message, ns: int) -> None:
        """Write one message (made by ``self.messages``) at bag time ``ns``."""
        kind = message.__msgtype__
        connection = self._connections.get(topic)
        if connection is None:
            connection = self._connections[topic] = self._writer.add_connection(topic, kind, typestore=self.store)
        if self.format == "bag":
            data = self.store.serialize_ros1(message, kind)
        else:
            data = self.store.serialize_cdr(message, kind)
        self._writer.write(connection, int(ns), data)

    def close(self) -> Path:
        self._writer.close()
        if self.format in ("mcap", "db3"):  # the folder's one storage file is the bag
            os.replace(next((self._partial / self.path.stem).glob(f"*.{self.format}")), self.path)
        elif self.format == "folder":
            os.replace(self._partial / self.path.stem, self.path)
        else:
            os.replace(self._partial, self.path)
        if self._partial.is_dir():
            shutil.rmtree(self._partial)
        return self.path

    def abort(self) -> None:
        """Leave nothing behind (an interrupted write)."""
        try:
            self._writer.close()
        except Exception:  # the writer may be half closed already
            pass
        if self._partial.is_dir():
            shutil.rmtree(self._partial)
        else:
            self._partial.unlink(missing_ok=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()
