"""The readable part of a bag that ``rosbags`` refuses: a ROS 1 bag without its index (a recording that
was killed) or cut short, and a ROS 2 ``.mcap`` cut short (no summary or footer). A ROS 2 ``.db3`` is
an SQLite database, whole after a killed recording (only ``metadata.yaml`` is missing then, and the
``.db3`` is read without it); a ``.db3`` file cut short is beyond repair here.

Each reader here stands in for the storage reader of an ``AnyReader``, so deserialisation and
streaming are rosbags' own; it scans the file once, in order, keeps the records that are whole and
says where the readable part ends (``stopped``).
"""

from __future__ import annotations

import os
import struct
from collections import defaultdict
from io import BytesIO

MCAP_MAGIC = b"\x89MCAP0\r\n"
_MCAP_DATA_END = 0x0F  # the records after it are the summary and the footer
_MCAP_FOOTER = 0x02


class Ros1Salvage:
    """``rosbags.rosbag1.Reader`` over the whole chunks (and the whole records of a last, uncompressed
    chunk) of a ROS 1 bag, read in file order without its index."""

    @staticmethod
    def reader(path):
        from rosbags.rosbag1 import reader as bag1

        class Reader(bag1.Reader):
            stopped: str = ""

            def open(self) -> None:
                self.bio = self.path.open("rb")
                try:
                    _scan_ros1(self, bag1)
                except BaseException:
                    self.bio.close()
                    self.bio = None
                    raise

        return Reader(path)


def _scan_ros1(reader, bag1) -> None:
    bio = reader.bio
    size = os.fstat(bio.fileno()).st_size
    if not bio.readline().startswith(b"#ROSBAG V2.0"):
        raise bag1.ReaderError("not a ROS 1 bag (version 2.0)")
    bag1.Header.read(bio, bag1.RecordType.BAGHEADER)
    bio.seek(bag1.read_uint32(bio), os.SEEK_CUR)  # the bag header's padding
    connections: dict[int, object] = {}
    indexes: dict[int, list] = defaultdict(list)
    reader.chunks = {}
    stopped = ""
    while bio.tell() < size:
        pos = bio.tell()
        try:
            header = bag1.Header.read(bio)
            op = header.get_uint8("op")
            datasize = bag1.read_uint32(bio)
        except (bag1.ReaderError, struct.error, KeyError, ValueError) as exc:
            stopped = f"a damaged record at byte {pos} ({exc})"
            break
        datapos = bio.tell()
        whole = datapos + datasize <= size
        if op == bag1.RecordType.CHUNK:
            compression = header.get_string("compression")
            if compression not in bag1.decompressors:
                raise bag1.ReaderError(f"chunk compression {compression!r} is not supported")
            if not whole and compression != "none":
                stopped = f"a chunk cut short at byte {pos}"
                break
            datasize = min(datasize, size - datapos)
            try:
                data = bag1.decompressors[compression](bio.read(datasize))
            except Exception as exc:  # bz2/lz4 say "corrupt" in their own ways
                stopped = f"a damaged chunk at byte {pos} ({exc})"
                break
            kept = _scan_chunk(data, pos, connections, indexes, reader, bag1)
            if kept < len(data):
                if compression == "none":
                    datasize = kept
                stopped = f"a record cut short in the chunk at byte {pos}"
            reader.chunks[pos] = bag1.Chunk(datasize, datapos, bag1.decompressors[compression])
            if stopped:
                break
        elif not whole:
            stopped = f"a record cut short at byte {pos}"
            break
        elif op == bag1.RecordType.CONNECTION:
            _add_connection(header, bio.read(datasize), connections, reader, bag1)
        else:  # index data, chunk info: the scan rebuilds them
            bio.seek(datasize, os.SEEK_CUR)
    reader.stopped = stopped
    reader.indexes = {cid: sorted(indexes[cid]) for cid in connections}
    reader.connections = [c._replace(msgcount=len(reader.indexes[c.id])) for c in connections.values()]
    reader.chunk_infos = []


def _scan_chunk(data: bytes, chunk_pos: int, connections, indexes, reader, bag1) -> int:
    """Index the message records of one chunk; return how many of its bytes are whole records."""
    chunk = BytesIO(data)
    end = 0
    while chunk.tell() < len(data):
        offset = chunk.tell()
        try:
            header = bag1.Header.read(chunk)
            op = header.get_uint8("op")
            size = bag1.read_uint32(chunk)
            body = chunk.read(size)
        except (bag1.ReaderError, struct.error, KeyError, ValueError):
            return end
        if len(body) < size:
            return end
        if op == bag1.RecordType.CONNECTION:
            _add_connection(header, body, connections, reader, bag1)
        elif op == bag1.RecordType.MSGDATA:
            indexes[header.get_uint32("conn")].append(bag1.IndexData(header.get_time("time"), chunk_pos, offset))
        end = chunk.tell()
    return end


def _add_connection(header, body: bytes, connections, reader, bag1) -> None:
    from rosbags.interfaces import Connection, ConnectionExtRosbag1, MessageDefinition, MessageDefinitionFormat
    from rosbags.typesys.msg import normalize_msgtype

    cid = header.get_uint32("conn")
    if cid in connections:
        return
    fields = bag1.Header.read(BytesIO(struct.pack("<L", len(body)) + body))
    latching = fields.get_string("latching") if "latching" in fields else ""
    connections[cid] = Connection(
        cid, bag1.normalize(header.get_string("topic")), normalize_msgtype(fields.get_string("type")),
        MessageDefinition(MessageDefinitionFormat.MSG, fields.get_string("message_definition")),
        fields.get_string("md5sum"), 0,
        ConnectionExtRosbag1(fields.get_string("callerid") if "callerid" in fields else None,
                             int(latching) if latching else None), reader)


def mcap_reader(path):
    """``rosbags``' MCAP reader over the whole records before the point where a cut-short file ends."""
    from rosbags.rosbag2 import storage_mcap

    class Reader(storage_mcap.McapReader):
        stopped: str = ""

        def _open(self) -> None:
            bio = self.bio
            size = os.fstat(bio.fileno()).st_size
            if bio.read(8) != MCAP_MAGIC:
                raise storage_mcap.ReaderError("not an MCAP file")
            op = bio.read(1)
            if op != b"\x01":
                raise storage_mcap.ReaderError("MCAP file without its header record")
            bio.seek(struct.unpack("<Q", bio.read(8))[0], os.SEEK_CUR)
            self.data_start = bio.tell()
            end, self.stopped = _mcap_whole_records(bio, self.data_start, size)
            self.data_end = end
            self.meta_scan()
            counts = self.statistics.channel_message_counts
            self.connections = [c._replace(msgcount=counts.get(c.id, 0)) for c in self.connections]
            s = self.statistics
            self.metadata = self.metadata._replace(
                duration=s.end_time - s.start_time + 1 if s.message_count else 0,
                start_time=s.start_time if s.message_count else 2**63 - 1,
                end_time=s.end_time + 1 if s.message_count else 0, message_count=s.message_count)

    return Reader(path)


def _mcap_whole_records(bio, start: int, size: int) -> tuple[int, str]:
    """The end of the whole top-level records from ``start``, and why the readable part ends there."""
    pos = start
    while pos < size:
        bio.seek(pos)
        head = bio.read(9)
        if len(head) < 9:
            return pos, f"a record cut short at byte {pos}"
        op, length = head[0], struct.unpack("<Q", head[1:])[0]
        if op in (_MCAP_DATA_END, _MCAP_FOOTER):
            return pos, ""
        if pos + 9 + length > size:
            return pos, f"a record cut short at byte {pos}"
        pos += 9 + length
    return pos, "the end of the file, without a summary or footer"

