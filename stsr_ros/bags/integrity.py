"""CRC checks of mcap files: which chunks, and whether the data section and the summary, are as they were written.

An mcap file carries a CRC32 of each chunk's uncompressed records, of the data section (in the Data End record) and of
the summary (in the footer); a CRC of 0 means "not computed". The team bags written here (``FlushingWriter``) carry
chunk and summary CRCs; ``ros2 bag record -s mcap`` writes chunk CRCs. Without these checks a flipped byte in a
chunk silently changed or dropped messages (seen in 20 of 30 trials with 4 flipped bytes).

- :func:`check_summary` is cheap (the summary is small): the reader runs it when it opens a bag.
- :func:`scan_mcap` (over :func:`iter_mcap`) walks the whole file record by record, checking each chunk: the reader
  runs it to name the damaged chunk when a read fails, ``repair`` to drop damaged chunks and report them, ``info`` to
  report them.
"""

from __future__ import annotations

import struct
from binascii import crc32
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from struct import unpack_from

from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2.storage_mcap import decompress

from stsr_ros.bags.errors import BagFormatError

__all__ = ["MCAP_MAGIC", "ChunkDamage", "McapScan", "check_summary", "iter_mcap", "scan_mcap"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 0x02
_CHUNK = 0x06
_DATA_END = 0x0F
_KNOWN_OPS = frozenset(range(0x01, 0x11))
_FOOTER_LENGTH = 1 + 8 + 20  # opcode, record length, summary_start u64 + summary_offset_start u64 + summary_crc u32


@dataclass(frozen=True)
class ChunkDamage:
    """One chunk that failed its check: where it is and why."""

    offset: int
    """Byte offset of the chunk record in the mcap file."""
    start_time: int
    end_time: int
    """Log time range (ns) its header claims; the messages in it are lost."""
    reason: str


@dataclass
class McapScan:
    """What :func:`scan_mcap` found: the verified records, the damaged chunks and where the readable part ends."""

    damaged: list[ChunkDamage] = field(default_factory=list)
    unverified_chunks: int = 0
    """Chunks written without a CRC (0): read as they are, since nothing can check them."""
    end: int = 0
    """Offset where scanning stopped: a data end, a cut-off record or a record whose framing cannot be trusted."""
    complete: bool = False
    """The data section ended (its Data End record, or the footer of a file without one)."""
    data_crc_ok: bool | None = None
    """The Data End CRC matched (None: absent or not reached)."""


def _chunk_records(data: bytes) -> Iterator[tuple[int, bytes]]:
    position = 0
    while position + 9 <= len(data):
        op, length = data[position], int.from_bytes(data[position + 1 : position + 9], "little")
        yield op, data[position + 9 : position + 9 + length]
        position += 9 + length


def _open_chunk(body: bytes) -> tuple[int, int, bytes, int]:
    """(start time, end time, uncompressed records, stored crc) of a chunk body; ReaderError/ValueError if damaged."""
    start_time, end_time, uncompressed_size = unpack_from("<QQQ", body, 0)
    (crc,) = unpack_from("<I", body, 24)
    (name_length,) = unpack_from("<I", body, 28)
    compression = body[32 : 32 + name_length].decode()
    (compressed_size,) = unpack_from("<Q", body, 32 + name_length)
    offset = 40 + name_length
    if offset + compressed_size != len(body):
        raise ValueError(f"chunk sizes disagree (records {compressed_size} bytes, body {len(body)})")
    return start_time, end_time, decompress(body[offset:], compression, uncompressed_size, crc), crc


def iter_mcap(path: Path, scan: McapScan) -> Iterator[tuple[int, bytes, bool]]:
    """Yield (opcode, record body, verified) of the data section of ``path`` in file order, chunks replaced by their
    inner records, filling ``scan`` as it goes (complete once the generator is exhausted); see :func:`scan_mcap`.

    The file is streamed one record at a time: a bag of many GB is checked in the memory of its largest chunk.
    """
    size = path.stat().st_size
    with path.open("rb") as stream:
        magic = stream.read(8)
        if magic != MCAP_MAGIC:
            raise BagFormatError(f"bag file {str(path)!r} does not start with the MCAP magic; it is not an mcap file")
        running, position = crc32(magic), 8
        while position + 9 <= size:
            header = stream.read(9)
            op, length = header[0], int.from_bytes(header[1:], "little")
            if op not in _KNOWN_OPS or position + 9 + length > size:
                break  # cut off by a kill, or a damaged record header: the rest cannot be framed
            body = stream.read(length)
            if op == _DATA_END:
                (stored,) = unpack_from("<I", body, 0) if length >= 4 else (0,)
                if stored:
                    scan.data_crc_ok = running == stored
                scan.complete = True
                position += 9 + length
                break
            if op == _FOOTER:
                scan.complete = True
                break
            running = crc32(body, crc32(header, running))
            if op == _CHUNK:
                try:
                    start_time, end_time, inner, crc = _open_chunk(body)
                except (ReaderError, ValueError, struct.error, UnicodeDecodeError) as error:
                    start_time, end_time = unpack_from("<QQ", body, 0) if length >= 16 else (0, 0)
                    scan.damaged.append(ChunkDamage(position, start_time, end_time, str(error) or type(error).__name__))
                else:
                    scan.unverified_chunks += crc == 0
                    for inner_op, record in _chunk_records(inner):
                        yield inner_op, record, crc != 0
            else:
                yield op, body, False
            position += 9 + length
    scan.end = position


def scan_mcap(path: Path) -> McapScan:
    """Walk the data section of ``path``, checking every chunk's CRC (and the data section's, where stored).

    A chunk whose CRC (or size) is wrong is left out and listed in ``damaged``; scanning goes on after it when its
    record framing is intact. A record of unknown kind, or one that runs past the end of the file, ends the scan:
    nothing after it can be located reliably. The records themselves are not kept (:func:`iter_mcap` yields them).
    """
    scan = McapScan()
    for _ in iter_mcap(path, scan):
        pass
    return scan


def check_summary(path: Path) -> None:
    """Refuse an mcap file whose footer's summary CRC does not match its summary section (no-op where it is 0)."""
    with path.open("rb") as stream:
        stream.seek(0, 2)
        size = stream.tell()
        if size < 8 + _FOOTER_LENGTH + 8:
            return  # not a closed file; the reader reports it
        stream.seek(size - 8 - _FOOTER_LENGTH)
        footer = stream.read(_FOOTER_LENGTH)
        if footer[0] != _FOOTER:
            return
        summary_start, _, stored = unpack_from("<QQI", footer, 9)
        if not stored or not summary_start:
            return
        footer_start = size - 8 - _FOOTER_LENGTH
        if not 8 <= summary_start <= footer_start:
            actual = -1
        else:
            stream.seek(summary_start)
            # The CRC covers the summary section and the footer up to (not including) the CRC field itself.
            actual = crc32(stream.read(footer_start - summary_start + _FOOTER_LENGTH - 4))
    if actual != stored:
        raise BagFormatError(
            f"bag file {str(path)!r}: the summary section (index of chunks, channels and counts, from byte offset "
            f"{summary_start}) fails its CRC check; the file was changed or damaged. Run `python -m stsr_ros.bags "
            f"repair {path.parent}` to rebuild the index from the chunks that are intact, or drop the bag"
        )
