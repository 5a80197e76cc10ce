"""Columnar CDR decoding: many messages of one type decoded at once into numpy columns.

rosbags' generated deserializer builds one Python object per message (about 5 us each here), several times slower than
reading the raw bytes. The messages of one topic almost always share a layout, so this decoder walks the field list of
the bag's own definition once per batch and gathers every field of all messages with numpy indexing. It supports what
the stsr_msgs types use: primitive scalars, strings, nested messages and sequences/arrays of primitives; any other
type falls back to rosbags' deserializer with the same output.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.typesys.store import Typestore

from stsr_ros.bags.errors import BagFormatError

__all__ = ["Columns", "decode_columns"]

Columns = dict[str, npt.NDArray[Any]]
"""Field path (``header.stamp.sec``, ``observation``) -> one row per message. A sequence whose length is the same in
every message is a 2-D array; otherwise an object array of 1-D arrays."""

_NODE_BASE, _NODE_NAME, _NODE_ARRAY, _NODE_SEQUENCE = 1, 2, 3, 4

_PRIMITIVES: dict[str, np.dtype[Any]] = {
    "bool": np.dtype(np.uint8),
    "byte": np.dtype(np.uint8),
    "char": np.dtype(np.uint8),
    "int8": np.dtype("<i1"),
    "uint8": np.dtype("<u1"),
    "int16": np.dtype("<i2"),
    "uint16": np.dtype("<u2"),
    "int32": np.dtype("<i4"),
    "uint32": np.dtype("<u4"),
    "int64": np.dtype("<i8"),
    "uint64": np.dtype("<u8"),
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
}


class _UnsupportedLayoutError(Exception):
    """A field layout the columnar decoder does not handle; the caller falls back to rosbags."""


class _Batch:
    """The concatenated bytes of a batch and, per message, where its CDR payload starts and ends."""

    def __init__(self, datas: Sequence[bytes | memoryview], where: str) -> None:
        self.where = where
        self.count = len(datas)
        sizes = np.fromiter((len(d) for d in datas), dtype=np.int64, count=self.count)
        self.ends = np.cumsum(sizes)
        starts = self.ends - sizes
        self.buffer = np.frombuffer(b"".join(datas), dtype=np.uint8)
        if self.count and (int(sizes.min()) < 4):
            raise BagFormatError(
                f"{where}: a message of {int(sizes.min())} bytes has no CDR header; the bag is damaged"
            )
        # Encapsulation header: 0x00 0x01 = plain CDR, little endian (what every ROS 2 middleware writes on x86/arm).
        if self.count and not (np.all(self.buffer[starts] == 0) and np.all(self.buffer[starts + 1] == 1)):
            raise _UnsupportedLayoutError("not little-endian plain CDR")
        self.base = starts + 4
        self.position = np.zeros(self.count, dtype=np.int64)
        # Messages of one length and layout (the usual case) let fields be sliced from a 2-D view instead of gathered.
        self.uniform_size = int(sizes[0]) if self.count and bool(np.all(sizes == sizes[0])) else 0

    def align(self, size: int) -> None:
        if size > 1:
            self.position = (self.position + (size - 1)) & -size

    def check(self, nbytes: npt.NDArray[np.int64] | int, field: str) -> None:
        if np.any(self.base + self.position + nbytes > self.ends):
            raise BagFormatError(
                f"{self.where}: field {field!r} runs past the end of its message; the message is truncated or the "
                f"bag is damaged. Run `python -m stsr_ros.bags repair BAG` or drop this bag"
            )

    def take(self, nbytes: int) -> npt.NDArray[np.uint8]:
        """The next ``nbytes`` bytes of every message, as a (count, nbytes) array (position not advanced)."""
        if self.uniform_size and (self.count == 0 or bool(np.all(self.position == self.position[0]))):
            offset = 4 + (int(self.position[0]) if self.count else 0)
            rows = self.buffer.reshape(self.count, self.uniform_size)
            return np.ascontiguousarray(rows[:, offset : offset + nbytes])
        index = (self.base + self.position)[:, None] + np.arange(nbytes, dtype=np.int64)
        gathered: npt.NDArray[np.uint8] = self.buffer[index]
        return gathered


def _scalar(batch: _Batch, dtype: np.dtype[Any], field: str) -> npt.NDArray[Any]:
    batch.align(dtype.itemsize)
    batch.check(dtype.itemsize, field)
    values = batch.take(dtype.itemsize).view(dtype).reshape(batch.count)
    batch.position += dtype.itemsize
    return values


def _strings(batch: _Batch, field: str) -> npt.NDArray[np.object_]:
    lengths = _scalar(batch, _PRIMITIVES["uint32"], field).astype(np.int64)
    if np.any(lengths < 1):
        raise BagFormatError(f"{batch.where}: string field {field!r} has length 0 (CDR strings end in NUL); damaged")
    batch.check(lengths, field)
    out = np.empty(batch.count, dtype=object)
    for length in np.unique(lengths):
        rows = np.flatnonzero(lengths == length)
        if length == 1:
            out[rows] = ""
            continue
        index = (batch.base[rows] + batch.position[rows])[:, None] + np.arange(int(length) - 1, dtype=np.int64)
        raw = np.ascontiguousarray(batch.buffer[index]).view(f"S{int(length) - 1}").reshape(len(rows))
        unique, inverse = np.unique(raw, return_inverse=True)
        decoded = np.array([u.decode("utf-8", errors="replace") for u in unique], dtype=object)
        out[rows] = decoded[inverse]
    batch.position += lengths
    return out


def _primitive_block(
    batch: _Batch, dtype: np.dtype[Any], counts: npt.NDArray[np.int64], field: str, *, as_bool: bool
) -> Any:
    batch.check(counts * dtype.itemsize, field)
    if batch.count == 0 or bool(np.all(counts == counts[0])):
        width = int(counts[0]) if batch.count else 0
        block = batch.take(width * dtype.itemsize).view(dtype).reshape(batch.count, width)
        values: Any = block.astype(np.bool_) if as_bool else block
    else:
        values = np.empty(batch.count, dtype=object)
        for row in range(batch.count):
            start = int(batch.base[row] + batch.position[row])
            item = batch.buffer[start : start + int(counts[row]) * dtype.itemsize].view(dtype)
            values[row] = item.astype(np.bool_) if as_bool else item.copy()
    batch.position += counts * dtype.itemsize
    return values


def _walk(typestore: Typestore, typename: str, batch: _Batch, prefix: str, out: Columns) -> None:
    for name, (node, detail_) in typestore.fielddefs[typename][1]:
        field = f"{prefix}{name}"
        detail: Any = detail_
        if node == _NODE_NAME:
            _walk(typestore, str(detail), batch, f"{field}.", out)
        elif node == _NODE_BASE:
            kind = detail[0]
            if kind == "string":
                out[field] = _strings(batch, field)
            elif kind in _PRIMITIVES:
                values = _scalar(batch, _PRIMITIVES[kind], field)
                out[field] = values.astype(np.bool_) if kind == "bool" else values
            else:
                raise _UnsupportedLayoutError(kind)
        elif node in (_NODE_ARRAY, _NODE_SEQUENCE):
            (element_node, element_detail), bound = detail
            if element_node != _NODE_BASE or element_detail[0] not in _PRIMITIVES:
                raise _UnsupportedLayoutError(field)
            dtype = _PRIMITIVES[element_detail[0]]
            if node == _NODE_SEQUENCE:
                counts = _scalar(batch, _PRIMITIVES["uint32"], field).astype(np.int64)
                if dtype.itemsize > 4:
                    batch.position = np.where(counts > 0, (batch.position + 7) & -8, batch.position)
            else:
                batch.align(dtype.itemsize)
                counts = np.full(batch.count, bound, dtype=np.int64)
            out[field] = _primitive_block(batch, dtype, counts, field, as_bool=element_detail[0] == "bool")
        else:
            raise _UnsupportedLayoutError(field)


def _flatten(value: object, prefix: str, row: dict[str, object]) -> None:
    for name in getattr(value, "__dataclass_fields__", {}):
        if name.startswith("__"):
            continue
        item = getattr(value, name)
        if hasattr(item, "__dataclass_fields__"):
            _flatten(item, f"{prefix}{name}.", row)
        else:
            row[f"{prefix}{name}"] = item


def _decode_with_rosbags(
    typestore: Typestore, typename: str, datas: Sequence[bytes | memoryview], where: str
) -> Columns:
    rows: list[dict[str, object]] = []
    for data in datas:
        try:
            message = typestore.deserialize_cdr(data, typename)
        except Exception as error:  # rosbags raises several types (SerdeError, struct.error, IndexError)
            raise BagFormatError(f"{where}: a message cannot be decoded as {typename!r} ({error}); damaged") from error
        row: dict[str, object] = {}
        _flatten(message, "", row)
        rows.append(row)
    columns: Columns = {}
    for field in rows[0] if rows else []:
        values: list[Any] = [row[field] for row in rows]
        if isinstance(values[0], np.ndarray):
            if all(len(v) == len(values[0]) for v in values):
                columns[field] = np.stack(values)
            else:
                column = np.empty(len(values), dtype=object)
                column[:] = values
                columns[field] = column
        elif isinstance(values[0], str):
            columns[field] = np.array(values, dtype=object)
        else:
            columns[field] = np.array(values)
    return columns


def decode_columns(typestore: Typestore, typename: str, datas: Sequence[bytes | memoryview], where: str) -> Columns:
    """Decode ``datas`` (CDR payloads of ``typename`` as stored in a bag) into columns; ``where`` prefixes errors."""
    try:
        batch = _Batch(datas, where)
        out: Columns = {}
        _walk(typestore, typename, batch, "", out)
    except _UnsupportedLayoutError:
        return _decode_with_rosbags(typestore, typename, datas, where)
    return out
