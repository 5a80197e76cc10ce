"""Recovering the complete part of a bag whose recorder was killed before it closed the bag.

What a kill leaves depends on the storage (see :mod:`stsr_ros.bags.writer`):

- sqlite3: the database holds every committed message (the recorder commits about once a second); ``metadata.yaml``
  is missing, and a hot rollback journal may be next to the database. Opening it with sqlite rolls the journal back.
- mcap: the chunks written so far are complete, the last one may be cut off, and the summary, the footer and
  ``metadata.yaml`` are missing. The file is scanned record by record up to the first incomplete one.

In both cases the recovered messages are written into a fresh, fully indexed bag (rosbags, version 9) next to the
damaged one, which then replaces it: the storage file is swapped by rename and ``metadata.yaml`` is written last, so an
interrupted repair leaves the damaged bag as it was. The damaged storage file is kept as ``<file>.damaged``.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from struct import unpack_from

from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinitionFormat, Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.storage_mcap import decompress, get_qos
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from stsr_ros.bags.errors import BagFormatError
from stsr_ros.bags.writer import FlushingWriter

__all__ = ["RepairReport", "repair_bag"]

_MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RepairReport:
    """What a repair recovered."""

    bag: Path
    storage: str
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    discarded_bytes: int = 0
    damaged_copy: Path | None = None
    already_complete: bool = False


@dataclass(frozen=True)
class _Channel:
    topic: str
    msgtype: str
    encoding: str
    msgdef: str
    qos: tuple[Qos, ...]


def _storage_file(bag: Path) -> tuple[Path, str]:
    if bag.is_file():
        raise BagFormatError(f"bag {str(bag)!r} is a file; give the bag's directory (repair rewrites metadata.yaml)")
    if not bag.is_dir():
        raise BagFormatError(f"bag {str(bag)!r} does not exist")
    files = sorted([*bag.glob("*.mcap"), *bag.glob("*.db3")])
    if len(files) != 1:
        raise BagFormatError(
            f"bag {str(bag)!r} holds {len(files)} storage files {[f.name for f in files]!r}; repair handles a bag of "
            f"one .mcap or .db3 file (split bags: repair each split as its own bag)"
        )
    return files[0], "mcap" if files[0].suffix == ".mcap" else "sqlite3"


def _is_complete(bag: Path) -> bool:
    if not (bag / "metadata.yaml").exists():
        return False
    try:
        with Reader(bag) as reader:
            for _ in reader.messages():
                pass
    except (ReaderError, OSError, AssertionError):
        return False
    return True


def _scan_mcap(path: Path, report: RepairReport) -> Iterator[tuple[_Channel, int, bytes]]:
    """Yield (channel, log time, data) of every message in the complete records of an unfinished mcap file."""
    data = path.read_bytes() if path.stat().st_size < 1 << 30 else None
    stream = BytesIO(data) if data is not None else path.open("rb")
    try:
        if stream.read(8) != _MCAP_MAGIC:
            raise BagFormatError(f"bag file {str(path)!r} does not start with the MCAP magic; it is not an mcap file")
        schemas: dict[int, tuple[str, str, str]] = {}
        channels: dict[int, _Channel] = {}
        end = path.stat().st_size
        while True:
            start = stream.tell()
            head = stream.read(9)
            if len(head) < 9:
                break
            op, length = head[0], int.from_bytes(head[1:], "little")
            if start + 9 + length > end:
                break  # cut off by the kill
            body = stream.read(length)
            if op in (0x02, 0x0F):  # footer, data end: the rest is the summary
                start = end
                break
            records: list[tuple[int, bytes]]
            if op == 0x06:
                try:
                    (uncompressed_size,) = unpack_from("<Q", body, 16)
                    (crc,) = unpack_from("<I", body, 24)
                    (name_length,) = unpack_from("<I", body, 28)
                    compression = body[32 : 32 + name_length].decode()
                    (compressed_size,) = unpack_from("<Q", body, 32 + name_length)
                    offset = 40 + name_length
                    inner = decompress(body[offset : offset + compressed_size], compression, uncompressed_size, crc)
                except (ReaderError, ValueError, IndexError, UnicodeDecodeError):
                    break  # a damaged chunk: what follows cannot be trusted
                records = list(_records(inner))
            else:
                records = [(op, body)]
            for record_op, record in records:
                if record_op == 0x03:
                    (key,) = unpack_from("<H", record, 0)
                    name, position = _string(record, 2)
                    encoding, position = _string(record, position)
                    text, _ = _string(record, position)
                    schemas[key] = (name, encoding, text)
                elif record_op == 0x04:
                    key, schema_id = unpack_from("<HH", record, 0)
                    topic, position = _string(record, 4)
                    encoding, position = _string(record, position)
                    (meta_length,) = unpack_from("<I", record, position)
                    metadata = record[position + 4 : position + 4 + meta_length]
                    name, schema_encoding, text = schemas.get(schema_id, ("", "", ""))
                    channels[key] = _Channel(topic, name, schema_encoding, text, tuple(get_qos(metadata)))
                elif record_op == 0x05:
                    channel_id, _, log_time = unpack_from("<HIQ", record, 0)
                    if channel_id in channels:
                        yield channels[channel_id], log_time, record[22:]
        report.discarded_bytes = end - start
    finally:
        stream.close()


def _records(data: bytes) -> Iterator[tuple[int, bytes]]:
    position = 0
    while position + 9 <= len(data):
        op, length = data[position], int.from_bytes(data[position + 1 : position + 9], "little")
        yield op, data[position + 9 : position + 9 + length]
        position += 9 + length


def _string(data: bytes, position: int) -> tuple[str, int]:
    (length,) = unpack_from("<I", data, position)
    return data[position + 4 : position + 4 + length].decode(), position + 4 + length


def _scan_sqlite(path: Path) -> Iterator[tuple[_Channel, int, bytes]]:
    # A plain read-write open rolls back a hot journal left by the kill; rosbags opens databases immutable, which
    # would read the half-written pages instead.
    try:
        database = sqlite3.connect(f"file:{path}", uri=True)
        try:
            result = database.execute("PRAGMA integrity_check").fetchone()
        finally:
            database.close()
    except sqlite3.DatabaseError as error:
        raise BagFormatError(
            f"bag file {str(path)!r} is not a readable sqlite3 database ({error}); cannot repair"
        ) from error
    if not result or result[0] != "ok":
        raise BagFormatError(f"bag file {str(path)!r} fails sqlite's integrity check ({result!r}); cannot repair")
    try:
        with Reader(path) as reader:
            channels = {
                c.id: _Channel(
                    c.topic, c.msgtype, "ros2msg" if c.msgdef.format == MessageDefinitionFormat.MSG else "ros2idl",
                    c.msgdef.data,
                    tuple(c.ext.offered_qos_profiles) if isinstance(c.ext, ConnectionExtRosbag2) else ())
                for c in reader.connections
            }
            for connection, timestamp, data in reader.messages():
                yield channels[connection.id], timestamp, data
    except ReaderError as error:
        raise BagFormatError(f"bag file {str(path)!r} cannot be read ({error}); cannot repair") from error


def _rihs01(channel: _Channel) -> str:
    if not channel.msgdef.strip() or channel.encoding != "ros2msg":
        return ""
    try:
        store = get_typestore(Stores.ROS2_JAZZY)
        types = get_types_from_msg(channel.msgdef, channel.msgtype)
        store.register({k: v for k, v in types.items() if k not in store.fielddefs or k == channel.msgtype})
        return store.hash_rihs01(channel.msgtype)
    except TypesysError:
        return ""


def repair_bag(bag: Path | str) -> RepairReport:
    """Make the bag at ``bag`` readable again, keeping every message of its complete part; see the module doc."""
    bag = Path(bag)
    storage_file, storage = _storage_file(bag)
    report = RepairReport(bag, storage)
    if _is_complete(bag):
        report.already_complete = True
        with Reader(bag) as reader:
            report.messages = reader.message_count
            report.topics = {c.topic: c.msgcount for c in reader.connections}
        return report

    work = bag / ".repair"
    if work.exists():
        shutil.rmtree(work)  # left by an interrupted repair; never holds anything else
    work.mkdir()
    target = work / bag.name
    try:
        messages = _scan_mcap(storage_file, report) if storage == "mcap" else _scan_sqlite(storage_file)
        writer = FlushingWriter(target, storage=storage)
        writer.open()
        connections: dict[_Channel, Connection] = {}
        try:
            for channel, timestamp, data in messages:
                connection = connections.get(channel)
                if connection is None:
                    connection = writer.add_connection(
                        channel.topic, channel.msgtype, msgdef=channel.msgdef, rihs01=_rihs01(channel) or "unknown",
                        offered_qos_profiles=list(channel.qos),
                    )
                    connections[channel] = connection
                writer.write(connection, timestamp, data)
                report.messages += 1
                report.topics[channel.topic] = report.topics.get(channel.topic, 0) + 1
        except BaseException:
            writer.abort()
            raise
        writer.close()
        if report.messages == 0:
            raise BagFormatError(f"bag {str(bag)!r}: no complete message could be recovered from {storage_file.name!r}")
        repaired = target / f"{bag.name}{storage_file.suffix}"
        report.damaged_copy = storage_file.with_name(storage_file.name + ".damaged")
        storage_file.replace(report.damaged_copy)
        for leftover in (storage_file.with_name(storage_file.name + "-journal"),
                         storage_file.with_name(storage_file.name + "-wal")):
            if leftover.exists():
                leftover.unlink()
        repaired.replace(bag / repaired.name)
        (target / "metadata.yaml").replace(bag / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report

