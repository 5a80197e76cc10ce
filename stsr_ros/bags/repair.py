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
import struct
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from struct import unpack_from

from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinitionFormat, Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.storage_mcap import get_qos
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from stsr_ros.bags.errors import BagFormatError
from stsr_ros.bags.integrity import ChunkDamage, McapScan, iter_mcap
from stsr_ros.bags.reader import open_reader
from stsr_ros.bags.writer import FlushingWriter

__all__ = ["RepairReport", "repair_bag"]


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
    damaged_chunks: list[ChunkDamage] = field(default_factory=list)
    """mcap chunks that failed their CRC check and were left out (their messages are lost, not changed)."""
    unverified_chunks: int = 0
    """mcap chunks written without a CRC, kept as they are (nothing can check them)."""
    damaged_records: int = 0
    """Records outside any chunk that could not be parsed, left out."""

    @property
    def lost_time_ranges(self) -> list[tuple[int, int]]:
        """Log time ranges (ns) of the damaged chunks' messages."""
        return [(d.start_time, d.end_time) for d in self.damaged_chunks]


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
        with closing(open_reader(bag)) as reader:
            for _ in reader.messages():
                pass
    except (BagFormatError, ReaderError, OSError, AssertionError):
        return False
    return True


def _scan_mcap(path: Path, report: RepairReport) -> Iterator[tuple[_Channel, int, bytes]]:
    """Yield (channel, log time, data) of every message in the intact chunks of a damaged or unfinished mcap file.

    Chunks that fail their CRC are left out and listed in ``report.damaged_chunks``: their messages are lost, never
    passed on changed.
    """
    scan = McapScan()
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, _Channel] = {}
    for op, record, _ in iter_mcap(path, scan):
        try:
            if op == 0x03:
                (key,) = unpack_from("<H", record, 0)
                name, position = _string(record, 2)
                encoding, position = _string(record, position)
                text, _ = _string(record, position)
                schemas[key] = (name, encoding, text)
            elif op == 0x04:
                key, schema_id = unpack_from("<HH", record, 0)
                topic, position = _string(record, 4)
                encoding, position = _string(record, position)
                (meta_length,) = unpack_from("<I", record, position)
                metadata = record[position + 4 : position + 4 + meta_length]
                name, schema_encoding, text = schemas.get(schema_id, ("", "", ""))
                channels[key] = _Channel(topic, name, schema_encoding, text, tuple(get_qos(metadata)))
            elif op == 0x05:
                channel_id, _, log_time = unpack_from("<HIQ", record, 0)
                if channel_id in channels:
                    yield channels[channel_id], log_time, record[22:]
        except (struct.error, UnicodeDecodeError, ValueError, IndexError):
            report.damaged_records += 1  # outside any CRC-checked chunk: nothing says what it held
    report.damaged_chunks = list(scan.damaged)
    report.unverified_chunks = scan.unverified_chunks
    report.discarded_bytes = 0 if scan.complete else path.stat().st_size - scan.end


def _string(data: bytes, position: int) -> tuple[str, int]:
    (length,) = unpack_from("<I", data, position)
    if position + 4 + length > len(data):
        raise ValueError("string runs past its record")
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
                    c.topic,
                    c.msgtype,
                    "ros2msg" if c.msgdef.format == MessageDefinitionFormat.MSG else "ros2idl",
                    c.msgdef.data,
                    tuple(c.ext.offered_qos_profiles) if isinstance(c.ext, ConnectionExtRosbag2) else (),
                )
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
                        channel.topic,
                        channel.msgtype,
                        msgdef=channel.msgdef,
                        rihs01=_rihs01(channel) or "unknown",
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
        for leftover in (
            storage_file.with_name(storage_file.name + "-journal"),
            storage_file.with_name(storage_file.name + "-wal"),
        ):
            if leftover.exists():
                leftover.unlink()
        repaired.replace(bag / repaired.name)
        (target / "metadata.yaml").replace(bag / "metadata.yaml")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report
