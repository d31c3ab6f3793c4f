"""A bag open for streaming: its topics, and the messages of one topic one at a time.

``BagReader`` opens a ROS 1 ``.bag``, a ROS 2 bag folder, or a single ``.db3`` or ``.mcap`` file with
``rosbags``' ``AnyReader``. Nothing is loaded whole: ``TopicStream`` reads a topic's messages in
bag-time order and deserialises only the one asked for; going back restarts the stream.
A bag that rosbags refuses as truncated or unindexed is read as far as it goes (``salvage``).
"""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path

import numpy as np

from ..errors import InputError, LoopClosureWarning

ROS2_SUFFIXES = (".db3", ".mcap")
_READ_ERRORS = (struct.error, sqlite3.DatabaseError, EOFError, ValueError, KeyError, AssertionError)


def _reader_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error

    try:
        import apsw

        extra: tuple = (apsw.Error,)
    except ImportError:  # rosbags without its sqlite driver
        extra = ()
    return (AnyReaderError, Ros1Error, Ros2Error, *_READ_ERRORS, *extra)


class BagCutShortWarning(LoopClosureWarning):
    """A bag was truncated or unindexed: only the part before the damage is read."""


class BagReader:
    """One bag, open until ``close``; ``stopped`` says where a truncated or unindexed bag's readable part ends."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(f"{self.path}: no such bag (a ROS 1 .bag, a ROS 2 bag folder, .db3 or .mcap)")
        self.stopped = ""
        self.reader = None
        self.reader = self._open()

    def _open(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        errors = (*_reader_errors(), FileNotFoundError)  # FileNotFoundError: a ROS 2 folder without metadata.yaml
        default = get_typestore(Stores.LATEST)  # for ROS 2 bags that carry no message definitions
        refused = ""
        for path in self._candidates():
            try:
                reader = AnyReader([path], default_typestore=default)
                reader.open()
                return reader
            except errors as exc:
                refused = refused or _message(exc)
            salvaged = self._salvage(AnyReader, path, default, errors)
            if salvaged is not None:
                return salvaged
        hint = "; an SQLite (.db3) bag cut short cannot be read" if self.path.suffix == ".db3" else ""
        raise InputError(f"{self.path}: not a readable bag ({refused}){hint}")

    def _candidates(self) -> list[Path]:
        """The bag, and for a ROS 2 folder without its metadata.yaml (a recording that was killed) its one storage file."""
        if not self.path.is_dir() or (self.path / "metadata.yaml").is_file():
            return [self.path]
        files = sorted(p for p in self.path.iterdir() if p.suffix in ROS2_SUFFIXES)
        return [self.path] + files[:1] if len(files) == 1 else [self.path]

    def _salvage(self, AnyReader, path: Path, default, errors):
        from . import salvage

        if path.suffix not in (".bag", ".mcap"):
            return None
        try:
            reader = AnyReader([path], default_typestore=default)
            if path.suffix == ".bag":
                owner = reader.readers[0] = salvage.Ros1Salvage.reader(path)
            else:  # the storage reader inside rosbags' ROS 2 reader
                owner = reader.readers[0].storage = salvage.mcap_reader(path)
            reader.open()
        except errors:
            return None
        self.stopped = owner.stopped or "its end, without an index"
        return reader

    def warn_if_cut_short(self, what: str) -> None:
        """Say once, as a warning, that only part of a truncated or unindexed bag is read (``what``: of what)."""
        if self.stopped:
            import warnings

            warnings.warn(f"{self.path}: truncated or unindexed; read as far as {self.stopped}: {what}",
                          BagCutShortWarning, stacklevel=3)

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()
            self.reader = None

    def __del__(self) -> None:  # a source is dropped, not closed: its file goes with it
        try:
            self.close()
        except Exception:  # interpreter shutdown, or a reader that failed to open
            pass

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time) if self.reader.message_count else 0

    def topics(self) -> dict[str, str]:
        """Each topic's message type."""
        return {name: info.msgtype or "mixed types" for name, info in sorted(self.reader.topics.items())}

    def describe_topics(self) -> str:
        return ", ".join(f"{name} ({kind})" for name, kind in self.topics().items()) or "none"

    def connections(self, topic: str, types: tuple[str, ...], option: str) -> list:
        """The connections of ``topic`` (given by ``option``), which must carry one of ``types``."""
        found = [c for c in self.reader.connections if c.topic == topic]
        if not found:
            raise InputError(f"{self.path}: no topic {topic!r} ({option}=); the bag has: {self.describe_topics()}")
        wrong = sorted({c.msgtype for c in found} - set(types))
        if wrong:
            raise InputError(f"{self.path}: topic {topic} ({option}=) carries {', '.join(wrong)}, "
                             f"not {' or '.join(types)}")
        return found

    def count(self, connections: list) -> int:
        return int(sum(c.msgcount for c in connections))

    def log_times(self, connections: list) -> np.ndarray:
        """The bag times (ns) of the connections' messages, in order, from the bag's index where it has one
        (a ROS 1 bag's index, an MCAP file's message indexes, an SQLite bag's timestamp column), else by
        one pass over the messages that keeps only their times."""
        found = [index_times(c) for c in connections]
        if all(times is not None for times in found):
            return np.sort(np.concatenate([np.asarray(t, dtype=np.int64) for t in found] or [np.zeros(0, np.int64)]))
        stream = TopicStream(self, connections, "")
        return np.asarray(list(stream.times()), dtype=np.int64)

    def first(self, connections: list):
        """The first message of these connections, deserialised (None when there is none)."""
        stream = TopicStream(self, connections, "")
        try:
            return stream.get(0)[1]
        except IndexError:
            return None


def index_times(connection) -> list[int] | None:
    """The bag times of one connection's messages from its storage's index, or None where there is none."""
    owner = connection.owner
    storages = getattr(owner, "storages", None)
    if storages is not None:  # a ROS 2 folder: the same topic in each of its storage files
        parts = []
        for storage in storages:
            for c in storage.connections:
                if c.topic == connection.topic and c.msgtype == connection.msgtype:
                    times = index_times(c)
                    if times is None:
                        return None
                    parts.extend(times)
        return parts
    indexes = getattr(owner, "indexes", None)
    if isinstance(indexes, dict) and connection.id in indexes:  # ROS 1
        return [entry.time for entry in indexes[connection.id]]
    if getattr(owner, "chunks", None) and hasattr(owner, "bio"):  # MCAP with chunk indexes
        return _mcap_index_times(owner, connection.id)
    if getattr(owner, "dbconn", None) is not None:  # SQLite
        rows = owner.dbconn.execute("SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp",
                                    (connection.id,))
        return [int(t) for (t,) in rows]
    return None


def _mcap_index_times(reader, channel: int) -> list[int] | None:
    """Log times from the MessageIndex records (op 0x07) after each chunk: metadata, no message is read."""
    times: list[int] = []
    bio = reader.bio
    for chunk in reader.chunks:
        offset = chunk.message_index_offsets.get(channel)
        if offset is None:
            if chunk.channel_count.get(channel, 0):
                return None
            continue
        bio.seek(offset)
        head = bio.read(15)
        if len(head) < 15 or head[0] != 0x07:
            return None
        channel_id, length = struct.unpack("<HI", head[9:15])
        if channel_id != channel:
            return None
        pairs = np.frombuffer(bio.read(length), dtype="<u8").reshape(-1, 2)
        times.extend(int(t) for t in pairs[:, 0])
    return times


def _message(exc: BaseException) -> str:
    text = " ".join(str(a) for a in exc.args) if exc.args else type(exc).__name__
    return text.replace("\n", " ").strip() or type(exc).__name__


class TopicStream:
    """The messages of some connections, in bag-time order, optionally within [start_ns, stop_ns)."""

    def __init__(self, bag: BagReader, connections: list, label: str, start_ns: int | None = None,
                 stop_ns: int | None = None) -> None:
        self.bag = bag
        self.connections = connections
        self.label = label or connections[0].topic
        self.start_ns, self.stop_ns = start_ns, stop_ns
        self._messages = None
        self._next = 0  # position of the message that ``_messages`` yields next

    def _restart(self) -> None:
        self._messages = self.bag.reader.messages(connections=self.connections, start=self.start_ns,
                                                  stop=self.stop_ns)
        self._next = 0

    def _raw(self):
        """The next (connection, bag time, raw bytes), or an InputError saying where the bag stopped."""
        try:
            item = next(self._messages)
        except StopIteration:
            raise IndexError(self._next) from None
        except _reader_errors() as exc:
            self._messages = iter(())
            raise InputError(f"{self.bag.path}: {self.label} unreadable after {self._next} messages: the bag "
                             f"stops there ({_message(exc)})") from None
        self._next += 1
        return item

    def times(self):
        self._restart()
        while True:
            try:
                yield self._raw()[1]
            except IndexError:
                return

    def get(self, k: int):
        """(bag time in ns, deserialised message) of the k-th message; IndexError past the last."""
        if self._messages is None or k < self._next:
            self._restart()
        while self._next < k:
            self._raw()
        connection, t, raw = self._raw()
        try:
            return t, self.bag.reader.deserialize(raw, connection.msgtype)
        except _reader_errors() as exc:
            raise InputError(f"{self.bag.path}: message {k} of {self.label} at bag time "
                             f"{(t - self.bag.start_ns) * 1e-9:.3f} s does not deserialise ({_message(exc)})") from None
