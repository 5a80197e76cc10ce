"""Writing team bags with rosbags: the recorder's crash-tolerant storage, and a writer of serialized team messages.

rosbags' writers keep everything needed to read a bag until ``close``: sqlite3 commits once at the end and mcap writes
its index last. A recorder that is killed must leave the recorded part readable, so :class:`FlushingWriter` adds
:meth:`FlushingWriter.flush`: sqlite3 commits the open transaction (the database file is then complete up to that
point; only ``metadata.yaml`` is missing, which ``repair`` regenerates), mcap closes the open chunk and flushes the
file (the chunks are complete; only the summary and footer are missing, which ``repair`` rebuilds).

rosbags writes every mcap CRC as 0 ("not computed"), so nothing could tell a damaged chunk from a good one; the mcap
writer here fills in each chunk's CRC and the summary's (see :mod:`stsr_ros.bags.integrity`).
"""

from __future__ import annotations

import os
import re
from binascii import crc32
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

from stsr_ros import bag_schema
from stsr_ros.contract import TeamSpec
from stsr_ros.topics import ACTION, ACTION_TYPE, EPISODE, EPISODE_TYPE, OBSERVATION, OBSERVATION_TYPE, robot_topic

__all__ = ["STORAGE_PLUGINS", "FlushingWriter", "TeamBagWriter"]

STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
"""Storage names as ``ros2 bag record -s`` takes them."""


ROS_DISTRO = os.environ.get("ROS_DISTRO") or "jazzy"
"""``ros_distro`` of the bags' metadata."""


def _with_ros_distro(metadata_yaml: str) -> str:
    # rosbags' metadata ends its rosbag2_bagfile_information map with exactly one `ros_distro: rosbags` line.
    return re.sub(r"^(\s*ros_distro:) rosbags$", rf"\1 {ROS_DISTRO}", metadata_yaml, count=1, flags=re.M)


class _FlushingSqlite3Writer(Sqlite3Writer):
    def flush(self) -> None:
        self.conn.commit()


class _FlushingMcapWriter(McapWriter):
    def close_chunk(self) -> None:
        # The chunk record begins with opcode (1), length (8), start/end time and uncompressed size (3 x 8); its
        # CRC32 of the uncompressed records follows, written as 0 by rosbags and set here.
        crc = crc32(self.chunk.bio.getbuffer())
        chunk_start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        self.bio.seek(chunk_start + 9 + 24)
        self.bio.write(crc.to_bytes(4, "little"))
        self.bio.seek(end)

    def close(self, version: int, metadata: str) -> None:
        super().close(version, metadata)
        # The footer (opcode, length, summary_start, summary_offset_start, summary_crc) sits before the end magic;
        # the CRC covers the summary section and the footer up to the CRC field.
        with self.path.open("r+b") as stream:
            size = stream.seek(0, 2)
            footer_start = size - 8 - 29
            stream.seek(footer_start + 9)
            summary_start = int.from_bytes(stream.read(8), "little")
            if summary_start:
                stream.seek(summary_start)
                crc = crc32(stream.read(footer_start + 25 - summary_start))
                stream.seek(footer_start + 25)
                stream.write(crc.to_bytes(4, "little"))

    def flush(self) -> None:
        if self.chunk.bio.tell():
            self.close_chunk()
        self.bio.flush()


class FlushingWriter(Writer):
    """rosbags' rosbag2 writer (always version 9) with :meth:`flush`, which makes what was written survive a kill."""

    STORAGE_PLUGINS: Mapping[StoragePlugin, Any] = {
        StoragePlugin.SQLITE3: _FlushingSqlite3Writer,
        StoragePlugin.MCAP: _FlushingMcapWriter,
    }

    def __init__(self, path: Path | str, *, storage: str = "mcap") -> None:
        if storage not in STORAGE_PLUGINS:
            raise ValueError(f"storage {storage!r} is not one of {sorted(STORAGE_PLUGINS)!r}")
        super().__init__(path, version=9, storage_plugin=STORAGE_PLUGINS[storage])

    def flush(self) -> None:
        if self.storage is not None:
            self.storage.flush()  # type: ignore[attr-defined]

    def close(self) -> None:
        """Close as rosbags does, with ``ros_distro`` set as rosbag2 sets it (rosbags writes ``rosbags`` there).

        rosbags already writes every other field of rosbag2's version 9 metadata. ``ros2 bag record`` takes
        ``ros_distro`` from ``$ROS_DISTRO``; the messages here are Jazzy's, so it is ``jazzy`` when that is unset. Both
        copies get it: ``metadata.yaml`` and, in an mcap file, the ``rosbag2`` metadata record.
        """
        storage = self.storage
        if storage is not None:
            close_storage = storage.close

            def close_with_distro(version: int, metadata: str) -> None:
                close_storage(version, _with_ros_distro(metadata))

            storage.close = close_with_distro  # type: ignore[method-assign]
        super().close()
        if storage is not None:
            self.metapath.write_text(_with_ros_distro(self.metapath.read_text("utf8")), "utf8")


class TeamBagWriter:
    """Writes a team's observation, action and episode messages, serialized as the real stsr_msgs messages.

    Used to turn simulator rollouts into bags without running ROS (tests, benchmarks, offline conversion). Topics are
    the deployment's: ``/<robot>/observation``, ``/<robot>/action``, ``/episode``.
    """

    def __init__(
        self, path: Path | str, spec: TeamSpec, scenario: str, *, storage: str = "mcap", qos: Sequence[Qos] = ()
    ) -> None:
        self.spec = spec
        self.scenario = scenario
        self.typestore = bag_schema.stsr_typestore()
        self.writer = FlushingWriter(path, storage=storage)
        self.writer.open()
        self._observation: dict[str, Connection] = {}
        self._action: dict[str, Connection] = {}
        for agent in spec.agent_names:
            self._observation[agent] = self.writer.add_connection(
                robot_topic(agent, OBSERVATION), OBSERVATION_TYPE, typestore=self.typestore, offered_qos_profiles=qos
            )
            self._action[agent] = self.writer.add_connection(
                robot_topic(agent, ACTION), ACTION_TYPE, typestore=self.typestore, offered_qos_profiles=qos
            )
        self._episode = self.writer.add_connection(
            EPISODE, EPISODE_TYPE, typestore=self.typestore, offered_qos_profiles=qos
        )
        types = self.typestore.types
        self._Observation = types[OBSERVATION_TYPE]
        self._Action = types[ACTION_TYPE]
        self._Episode = types[EPISODE_TYPE]
        self._Header = types["std_msgs/msg/Header"]
        self._Time = types["builtin_interfaces/msg/Time"]

    def _header(self, time_ns: int) -> Any:
        return self._Header(self._Time(time_ns // 10**9, time_ns % 10**9), "")

    def observation(
        self,
        time_ns: int,
        agent: str,
        *,
        episode_id: int,
        step: int,
        observation: npt.NDArray[np.float32],
        action_mask: npt.NDArray[np.bool_],
        reward: float,
        terminated: bool,
        truncated: bool,
    ) -> None:
        message = self._Observation(
            self._header(time_ns),
            agent,
            self.spec.type_of(agent).name,
            episode_id,
            step,
            np.asarray(observation, np.float32),
            np.asarray(action_mask, np.bool_),
            float(reward),
            bool(terminated),
            bool(truncated),
        )
        self.writer.write(self._observation[agent], time_ns, self.typestore.serialize_cdr(message, OBSERVATION_TYPE))

    def action(
        self, time_ns: int, agent: str, *, episode_id: int, step: int, action: int, fallback: bool = False
    ) -> None:
        message = self._Action(self._header(time_ns), agent, episode_id, step, int(action), bool(fallback))
        self.writer.write(self._action[agent], time_ns, self.typestore.serialize_cdr(message, ACTION_TYPE))

    def episode(
        self,
        time_ns: int,
        *,
        episode_id: int,
        length: int,
        won: bool,
        episode_return: float,
        missing_actions: int,
        done: bool,
    ) -> None:
        message = self._Episode(
            self._header(time_ns),
            self.scenario,
            episode_id,
            length,
            bool(won),
            float(episode_return),
            missing_actions,
            bool(done),
        )
        self.writer.write(self._episode, time_ns, self.typestore.serialize_cdr(message, EPISODE_TYPE))

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> TeamBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.writer.abort()
