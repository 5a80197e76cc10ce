"""The stsr_msgs schema for bags, read from the package's own ``.msg`` files.

The ``.msg`` files of ``msg_schemas/`` are the single source of the schema: rclpy uses the code rosidl generated from
them, and this module registers the same text with a rosbags typestore, so nothing here restates a field. The files
are taken from the installed ROS package (``share/stsr_msgs/msg`` under an ament prefix, which is what rclpy runs
with), falling back to the source checkout's ``msg_schemas/msg``.

Only rosbags (and numpy) run here; rclpy is never imported, so bags can be read on a machine without ROS.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from functools import cache
from pathlib import Path

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from stsr_ros.errors import MessageDefinitionError

__all__ = [
    "MSG_PACKAGE",
    "MSG_TYPES",
    "check_bag",
    "check_bag_definitions",
    "msg_definition_dir",
    "stsr_typestore",
]

MSG_PACKAGE = "stsr_msgs"
"""ROS package name of the interfaces."""

MSG_TYPES = ("AgentObservation", "AgentAction", "EpisodeStatus", "AgentDiagnostics")
"""Message names of ``stsr_msgs``; each has ``msg/<name>.msg``."""

_SOURCE_MSG_DIR = Path(__file__).resolve().parents[1] / "msg_schemas" / "msg"


def _ament_prefixes() -> list[Path]:
    """AMENT_PREFIX_PATH in order, then sys.prefix (where the pip-built package installs its ROS tree)."""
    raw = os.environ.get("AMENT_PREFIX_PATH", "")
    prefixes = [Path(entry) for entry in raw.split(os.pathsep) if entry]
    prefixes.append(Path(sys.prefix))
    return prefixes


def msg_definition_dir() -> Path:
    """The folder whose ``<name>.msg`` files define stsr_msgs: the installed package first, then the checkout.

    An installed package counts as the ament index does it: ``share/ament_index/resource_index/packages/stsr_msgs``
    exists under the prefix.
    """
    searched: list[Path] = []
    for prefix in _ament_prefixes():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / MSG_PACKAGE
        msg_dir = prefix / "share" / MSG_PACKAGE / "msg"
        searched.append(msg_dir)
        if marker.is_file() and all((msg_dir / f"{name}.msg").is_file() for name in MSG_TYPES):
            return msg_dir
    searched.append(_SOURCE_MSG_DIR)
    if all((_SOURCE_MSG_DIR / f"{name}.msg").is_file() for name in MSG_TYPES):
        return _SOURCE_MSG_DIR
    msg = (
        f"no folder holds the stsr_msgs definitions {[f'{n}.msg' for n in MSG_TYPES]!r}; searched "
        f"{[str(p) for p in searched]!r}. Install the interface package (`make install`, or "
        f"`pip install ./msg_schemas`) or run from a source checkout that has msg_schemas/msg."
    )
    raise MessageDefinitionError(msg)


@cache
def _cached_typestore(msg_dir: Path) -> Typestore:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    for name in MSG_TYPES:
        text = (msg_dir / f"{name}.msg").read_text(encoding="utf-8")
        typestore.register(get_types_from_msg(text, f"{MSG_PACKAGE}/msg/{name}"))
    return typestore


def stsr_typestore(msg_dir: Path | None = None) -> Typestore:
    """A ROS 2 Jazzy typestore with the stsr_msgs types registered from their ``.msg`` files.

    ``msg_dir`` defaults to :func:`msg_definition_dir`. The store is built once per folder and shared; do not
    register other types in it.
    """
    return _cached_typestore((msg_dir or msg_definition_dir()).resolve())


def _fields_of(typestore: Typestore, typename: str) -> list[tuple[str, object]]:
    _, fields = typestore.fielddefs[typename]
    return [(name, desc) for name, desc in fields]


def _describe_difference(ours: list[tuple[str, object]], theirs: list[tuple[str, object]]) -> str:
    our_names = [name for name, _ in ours]
    their_names = [name for name, _ in theirs]
    if our_names != their_names:
        return f"fields {their_names!r} in the bag, {our_names!r} in stsr_msgs"
    changed = [name for (name, a), (_, b) in zip(ours, theirs, strict=True) if a != b]
    return f"field types of {changed!r} differ"


def check_bag_definitions(connections: Iterable[Connection], typestore: Typestore | None = None) -> None:
    """Raise :class:`MessageDefinitionError` if a bag connection stores an stsr_msgs definition that differs from ours.

    Only ``stsr_msgs/...`` connections are checked. The stored text (``.msg`` format, with its ``MSG:`` blocks for
    nested types, as ``ros2 bag record`` and rosbags both write it) is parsed and its fields compared with the
    definitions from :func:`msg_definition_dir`; comments and layout do not matter. A connection that stores no
    definition, or one in IDL form, is accepted if its RIHS01 type hash (when stored) matches ours.
    """
    ours_store = typestore or stsr_typestore()
    for connection in connections:
        typename = connection.msgtype
        if not typename.startswith(f"{MSG_PACKAGE}/"):
            continue
        if typename not in ours_store.fielddefs:
            msg = (
                f"topic {connection.topic!r} holds {typename!r}, which is not one of the stsr_msgs types "
                f"{[f'{MSG_PACKAGE}/msg/{n}' for n in MSG_TYPES]!r}; the bag was recorded with another version of "
                f"stsr_msgs. Read it with the stsr_msgs version that wrote it."
            )
            raise MessageDefinitionError(msg)
        definition = connection.msgdef
        if definition.format == MessageDefinitionFormat.MSG and definition.data.strip():
            try:
                theirs = get_types_from_msg(definition.data, typename)
            except TypesysError as error:
                msg = (
                    f"topic {connection.topic!r}: the stored definition of {typename!r} cannot be parsed "
                    f"({error}); the bag is damaged or was not written by ROS 2."
                )
                raise MessageDefinitionError(msg) from error
            their_fields: list[tuple[str, object]] = [(name, desc) for name, desc in theirs[typename][1]]
            our_fields = _fields_of(ours_store, typename)
            if their_fields != our_fields:
                difference = _describe_difference(our_fields, their_fields)
                msg = (
                    f"topic {connection.topic!r}: the bag's definition of {typename!r} differs from stsr_msgs "
                    f"({difference}). The bag was recorded with another version of stsr_msgs; read it with that "
                    f"version, or convert it."
                )
                raise MessageDefinitionError(msg)
        stored_hash = connection.digest
        if stored_hash.startswith("RIHS01_"):
            our_hash = ours_store.hash_rihs01(typename)
            if stored_hash != our_hash:
                msg = (
                    f"topic {connection.topic!r}: the bag's type hash of {typename!r} is {stored_hash!r}, stsr_msgs "
                    f"gives {our_hash!r}. The bag was recorded with another version of stsr_msgs; read it with that "
                    f"version, or convert it."
                )
                raise MessageDefinitionError(msg)


def check_bag(path: Path | str) -> None:
    """Open the rosbag2 (or rosbag1) bag at ``path`` and run :func:`check_bag_definitions` on its connections."""
    try:
        with AnyReader([Path(path)], default_typestore=stsr_typestore()) as reader:
            check_bag_definitions(reader.connections)
    except AnyReaderError as error:
        # rosbags refuses, among others, a bag whose stored definitions and type hashes disagree.
        msg = f"bag {str(path)!r} cannot be read: {error}. Check the path; a bag that fails this is damaged."
        raise MessageDefinitionError(msg) from error
