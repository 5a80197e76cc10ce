"""Streaming reader of a team's topics in a rosbag2 bag, as numpy row tables.

A bag is read in windows of a few thousand messages (never whole). Each window's messages are decoded per topic with
the message definitions stored in the bag (checked against ``msg_schemas/`` first) and checked against the team:
every observation has its type's size, every robot is in the team, every episode is of the expected scenario.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from itertools import islice
from operator import attrgetter, itemgetter
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from stsr_ros import bag_schema, topics
from stsr_ros.bags._cdr import Columns, decode_columns
from stsr_ros.bags.errors import BagContentError, BagFormatError, BagSchemaError
from stsr_ros.bags.integrity import check_summary, scan_mcap
from stsr_ros.contract import TeamSpec
from stsr_ros.errors import MessageDefinitionError
from stsr_ros.topics import ACTION_TYPE, EPISODE_TYPE, OBSERVATION_TYPE

__all__ = [
    "ACTION_TYPE",
    "EPISODE_TYPE",
    "OBSERVATION_TYPE",
    "ActionRows",
    "EpisodeRows",
    "ObservationRows",
    "TeamBag",
    "TeamTopics",
    "Window",
    "classify_topics",
    "open_reader",
]


_FIRST, _SECOND, _THIRD, _ID = itemgetter(0), itemgetter(1), itemgetter(2), attrgetter("id")
_EXPECTED_TYPE = {**topics.ROBOT_ROLES, "episode": EPISODE_TYPE}


@dataclass(frozen=True)
class TeamTopics:
    """The team's connections of one bag: robot name -> observation / action connection, and the episode topic."""

    observation: dict[str, Connection]
    action: dict[str, Connection]
    episode: tuple[Connection, ...]
    ignored: tuple[str, ...]


def _topic_role(topic: str) -> tuple[str, str]:
    """(role, robot) of a topic: ``/stalker_0/observation`` -> ("observation", "stalker_0"); robot "" for /episode."""
    parts = [p for p in topic.split("/") if p]
    if not parts:
        return "", ""
    last = parts[-1]
    if "/" + last == topics.EPISODE:
        return "episode", ""
    if last in topics.ROBOT_ROLES and len(parts) >= 2:
        return last, parts[-2]
    return "", ""


def classify_topics(bag: Path, connections: Sequence[Connection]) -> TeamTopics:
    """Sort a bag's connections into the team's roles; a team topic of the wrong type is a :class:`BagSchemaError`."""
    observation: dict[str, Connection] = {}
    action: dict[str, Connection] = {}
    episode: list[Connection] = []
    ignored: list[str] = []
    for connection in connections:
        role, robot = _topic_role(connection.topic)
        if not role:
            if connection.msgtype.startswith(f"{bag_schema.MSG_PACKAGE}/"):
                role = {v: k for k, v in _EXPECTED_TYPE.items()}.get(connection.msgtype, "unknown")
                if role != "unknown":
                    raise BagSchemaError(
                        f"bag {str(bag)!r}: topic {connection.topic!r} carries {connection.msgtype!r} but is not named "
                        f"/<robot>/{role} (or /episode); rename the topic when recording (ros2 bag record --remap)"
                    )
            ignored.append(connection.topic)
            continue
        expected = _EXPECTED_TYPE[role]
        if connection.msgtype != expected:
            raise BagSchemaError(
                f"bag {str(bag)!r}: topic {connection.topic!r} has message type {connection.msgtype!r}, a team's "
                f"{role} topic must carry {expected!r}; record the team's own topics, or leave this one out"
            )
        table = {"observation": observation, "action": action}.get(role)
        if table is not None:
            if robot in table:
                raise BagContentError(
                    f"bag {str(bag)!r}: robot {robot!r} has two {role} topics ({table[robot].topic!r} and "
                    f"{connection.topic!r}); record one team per bag"
                )
            table[robot] = connection
        elif role == "episode":
            episode.append(connection)
        else:
            ignored.append(connection.topic)
    return TeamTopics(observation, action, tuple(episode), tuple(ignored))


def _mcap_files(bag: Path) -> list[Path]:
    if bag.is_file():
        return [bag] if bag.suffix == ".mcap" else []
    return sorted(bag.glob("*.mcap"))


def open_reader(bag: Path) -> Reader:
    """rosbags' Reader of ``bag``, opened, or a :class:`BagFormatError` naming the file and what to do.

    A bag the recorder did not close (no metadata.yaml), a truncated or damaged file, and an mcap file whose summary
    fails its CRC are refused here, before any message is read.
    """
    if not bag.exists():
        raise BagFormatError(f"bag {str(bag)!r} does not exist; give the bag's directory (or its .mcap/.db3)")
    if bag.is_dir() and not (bag / "metadata.yaml").exists():
        raise BagFormatError(
            f"bag {str(bag)!r} has no metadata.yaml: the recording was interrupted before it closed. "
            f"Run `python -m stsr_ros.bags repair {bag}` to recover the recorded part"
        )
    for storage_file in _mcap_files(bag):
        check_summary(storage_file)
    try:
        reader = Reader(bag)
        reader.open()
    except (ReaderError, OSError, UnicodeDecodeError) as error:
        # A damaged sqlite3 database can hand rosbags undecodable topic and type names.
        hint = (
            f"run `python -m stsr_ros.bags repair {bag}` to recover the complete part"
            if "magic" in str(error) or "footer" in str(error).lower()
            else "the bag is truncated or corrupted; repair it or drop it"
        )
        raise BagFormatError(f"bag {str(bag)!r} cannot be opened ({error}); {hint}") from error
    except Exception as error:
        if type(error).__module__.startswith(("apsw", "sqlite")):
            raise BagFormatError(
                f"bag {str(bag)!r}: the database is damaged ({error}); run `python -m stsr_ros.bags repair {bag}` "
                "to recover what sqlite can still read, or drop it"
            ) from error
        raise
    return reader


def _damage_report(bag: Path) -> str:
    """Where the damage in ``bag``'s mcap files is, for an error message (the slow path: read failed already)."""
    found: list[str] = []
    for storage_file in _mcap_files(bag):
        try:
            scan = scan_mcap(storage_file)
        except BagFormatError as error:
            found.append(str(error))
            continue
        found.extend(
            f"{storage_file.name!r}: chunk at byte offset {d.offset} (log time {d.start_time}..{d.end_time} "
            f"ns) {d.reason}"
            for d in scan.damaged
        )
        if scan.data_crc_ok is False:
            found.append(f"{storage_file.name!r}: the data section fails its CRC")
    return "; ".join(found)


@dataclass
class ObservationRows:
    """Observations of the agents of one type, one row per message."""

    agent: npt.NDArray[np.int64]  # index into TeamSpec.agent_names
    episode_id: npt.NDArray[np.uint64]
    step: npt.NDArray[np.int64]
    observation: npt.NDArray[np.float32]  # (N, obs_size)
    action_mask: npt.NDArray[np.bool_]  # (N, n_actions)
    reward: npt.NDArray[np.float32]
    terminated: npt.NDArray[np.bool_]
    truncated: npt.NDArray[np.bool_]
    timestamp: npt.NDArray[np.int64]


@dataclass
class ActionRows:
    """Actions of all agents, one row per message."""

    agent: npt.NDArray[np.int64]
    episode_id: npt.NDArray[np.uint64]
    step: npt.NDArray[np.int64]
    action: npt.NDArray[np.int64]
    fallback: npt.NDArray[np.bool_]
    timestamp: npt.NDArray[np.int64]


@dataclass
class EpisodeRows:
    """Episode status messages, one row per message."""

    scenario: npt.NDArray[np.object_]
    episode_id: npt.NDArray[np.uint64]
    length: npt.NDArray[np.int64]
    won: npt.NDArray[np.bool_]
    episode_return: npt.NDArray[np.float32]
    missing_actions: npt.NDArray[np.int64]
    done: npt.NDArray[np.bool_]
    timestamp: npt.NDArray[np.int64]


@dataclass
class Window:
    """The decoded messages of one stretch of a bag; ``end_time`` is the last timestamp read (ns)."""

    observations: dict[str, ObservationRows]
    actions: ActionRows
    episodes: EpisodeRows
    end_time: int
    message_count: int = 0


def _bag_typestore(bag: Path, connections: Sequence[Connection]) -> Typestore:
    """A typestore built from the definitions stored in the bag, after checking them against msg_schemas."""
    # One connection per distinct (type, stored definition): a team bag has 2 x robots topics but three types.
    distinct = list({(c.msgtype, c.msgdef.data, c.digest): c for c in connections}.values())
    try:
        bag_schema.check_bag_definitions(distinct)
    except MessageDefinitionError as error:
        raise BagSchemaError(f"bag {str(bag)!r}: {error}") from error
    store = get_typestore(Stores.EMPTY)
    reference = bag_schema.stsr_typestore()
    for connection in distinct:
        if connection.msgtype in store.fielddefs:
            continue
        definition = connection.msgdef
        if definition.format == MessageDefinitionFormat.MSG and definition.data.strip():
            try:
                store.register(get_types_from_msg(definition.data, connection.msgtype))
            except TypesysError as error:
                raise BagSchemaError(
                    f"bag {str(bag)!r}: topic {connection.topic!r}: stored definition of {connection.msgtype!r} "
                    f"cannot be used ({error})"
                ) from error
        elif connection.msgtype not in store.fielddefs:
            # No definition stored (IDL form, or an old bag): check_bag_definitions accepted its type hash.
            store.register({connection.msgtype: reference.fielddefs[connection.msgtype]})
            for name, desc in reference.fielddefs.items():
                if name not in store.fielddefs and name.split("/")[0] in ("std_msgs", "builtin_interfaces"):
                    store.register({name: desc})
    return store


def _empty_observations(obs_size: int, n_actions: int) -> ObservationRows:
    return ObservationRows(
        np.zeros(0, np.int64),
        np.zeros(0, np.uint64),
        np.zeros(0, np.int64),
        np.zeros((0, obs_size), np.float32),
        np.zeros((0, n_actions), np.bool_),
        np.zeros(0, np.float32),
        np.zeros(0, np.bool_),
        np.zeros(0, np.bool_),
        np.zeros(0, np.int64),
    )


def _empty_actions() -> ActionRows:
    return ActionRows(
        np.zeros(0, np.int64),
        np.zeros(0, np.uint64),
        np.zeros(0, np.int64),
        np.zeros(0, np.int64),
        np.zeros(0, np.bool_),
        np.zeros(0, np.int64),
    )


def _empty_episodes() -> EpisodeRows:
    return EpisodeRows(
        np.zeros(0, object),
        np.zeros(0, np.uint64),
        np.zeros(0, np.int64),
        np.zeros(0, np.bool_),
        np.zeros(0, np.float32),
        np.zeros(0, np.int64),
        np.zeros(0, np.bool_),
        np.zeros(0, np.int64),
    )


def _concat(parts: Sequence[Any], empty: Any) -> Any:
    if not parts:
        return empty
    if len(parts) == 1:
        return parts[0]
    cls = type(parts[0])
    return cls(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in parts[0].__dataclass_fields__})


@dataclass
class TeamBag:
    """One bag opened for the team described by ``spec``; iterate :meth:`windows` to stream its messages.

    ``scenario``, when given, is what every ``/episode`` message must name. ``require_episode_topic`` makes a bag
    without ``/episode`` an error (the scenario cannot be checked without it).
    """

    path: Path
    spec: TeamSpec
    scenario: str | None = None
    require_episode_topic: bool = True
    topics: TeamTopics = field(init=False)
    message_count: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        reader = self._open()
        try:
            self.topics = classify_topics(self.path, reader.connections)
            self.message_count = reader.message_count
            self._typestore = _bag_typestore(self.path, reader.connections)
            self._check_topics()
        except BaseException:
            reader.close()
            raise
        # Kept open for the first windows() call: opening parses metadata.yaml, which costs as much as a small read.
        self._reader: Reader | None = reader

    def _open(self) -> Reader:
        return open_reader(self.path)

    def close(self) -> None:
        """Close the reader kept open between construction and the first :meth:`windows` (also done by windows)."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def _check_topics(self) -> None:
        bag = str(self.path)
        team = set(self.spec.agent_names)
        for role, table in (("observation", self.topics.observation), ("action", self.topics.action)):
            for robot, connection in table.items():
                if robot not in team:
                    raise BagContentError(
                        f"bag {bag!r}: topic {connection.topic!r} is robot {robot!r}, which is not in the run's team "
                        f"{sorted(team)!r}; the bag is from another scenario, give a run trained on that team"
                    )
            missing = [a for a in self.spec.agent_names if a not in table]
            if missing:
                raise BagContentError(
                    f"bag {bag!r}: no {role} topic for robots {missing!r} (expected /<robot>/{role}, field "
                    f"{role!r}); record all of the team's topics (the recorder's default)"
                )
        if self.require_episode_topic and not self.topics.episode:
            raise BagContentError(
                f"bag {bag!r}: no /episode topic ({EPISODE_TYPE!r}); the scenario cannot be checked. Record /episode"
            )

    def windows(self, window_messages: int = 65536) -> Iterator[Window]:
        """Stream the bag's team messages in timestamp order, ``window_messages`` at a time."""
        connections = [*self.topics.observation.values(), *self.topics.action.values(), *self.topics.episode]
        reader, self._reader = self._reader or self._open(), None
        last_time = 0
        try:
            messages = reader.messages(connections=connections)
            while True:
                try:
                    # islice + itemgetter keep the per-message work in C; everything after is per window.
                    chunk = list(islice(messages, window_messages))
                except (ReaderError, OSError, AssertionError, UnicodeDecodeError) as error:
                    where = _damage_report(self.path)
                    raise BagFormatError(
                        f"bag {str(self.path)!r}: reading failed after timestamp {last_time} ({error}"
                        f"{'; ' + where if where else ''}); the bag is truncated or corrupted. Run "
                        f"`python -m stsr_ros.bags repair {self.path}` to drop the damaged chunks (it reports what "
                        "they held), or drop the bag"
                    ) from error
                except Exception as error:
                    if type(error).__module__.startswith(("apsw", "sqlite")):
                        raise BagFormatError(
                            f"bag {str(self.path)!r}: the database is damaged ({error}); run "
                            f"`python -m stsr_ros.bags repair {self.path}` or drop it"
                        ) from error
                    raise
                if not chunk:
                    return
                ids = np.fromiter(map(_ID, map(_FIRST, chunk)), dtype=np.int64, count=len(chunk))
                stamps = np.fromiter(map(_SECOND, chunk), dtype=np.int64, count=len(chunk))
                datas = list(map(_THIRD, chunk))
                last_time = int(stamps[-1])
                yield self._decode(connections, ids, stamps, datas, last_time)
        finally:
            reader.close()

    def _decode(
        self,
        connections: Sequence[Connection],
        ids: npt.NDArray[np.int64],
        stamps: npt.NDArray[np.int64],
        datas: list[bytes],
        end_time: int,
    ) -> Window:
        # One decode per message type and agent type (not per topic): numpy's per-call cost is paid a few times per
        # window instead of once per robot.
        agent_index = {name: i for i, name in enumerate(self.spec.agent_names)}
        order = np.argsort(ids, kind="stable")
        present, first, sizes_of = np.unique(ids[order], return_index=True, return_counts=True)
        rows_of = {int(c): order[f : f + n] for c, f, n in zip(present, first, sizes_of, strict=True)}
        groups: dict[tuple[str, str], list[Connection]] = {}
        for connection in connections:
            if connection.id in rows_of:
                role, robot = _topic_role(connection.topic)
                key = (role, self.spec.type_of(robot).name if robot else "")
                groups.setdefault(key, []).append(connection)
        observations: dict[str, ObservationRows] = {
            t.name: _empty_observations(t.obs_size, t.n_actions) for t in self.spec.types
        }
        actions: list[ActionRows] = []
        episodes = _empty_episodes()
        for (role, type_name), members in groups.items():
            rows = np.concatenate([rows_of[c.id] for c in members])
            sizes = [len(rows_of[c.id]) for c in members]
            group_datas = [datas[r] for r in rows.tolist()]
            topic = np.repeat(np.array([c.topic for c in members], dtype=object), sizes)
            robots = np.repeat(np.array([_topic_role(c.topic)[1] for c in members], dtype=object), sizes)
            timestamp = stamps[rows]
            where = (
                f"bag {str(self.path)!r}, topic {members[0].topic!r}"
                if len(members) == 1
                else f"bag {str(self.path)!r}, topics {sorted({c.topic for c in members})!r}"
            )
            columns = decode_columns(self._typestore, members[0].msgtype, group_datas, where)
            if role == "observation":
                agent_type = self.spec[type_name]
                self._check_strings(topic, columns, "agent_id", robots)
                self._check_strings(topic, columns, "agent_type", agent_type.name)
                observation = self._matrix(
                    topic, columns, "observation", agent_type.obs_size, type_name=agent_type.name, rule="obs_size"
                )
                mask = self._matrix(
                    topic, columns, "action_mask", agent_type.n_actions, type_name=agent_type.name, rule="n_actions"
                )
                agent = np.repeat(np.array([agent_index[_topic_role(c.topic)[1]] for c in members], np.int64), sizes)
                observations[type_name] = ObservationRows(
                    agent,
                    columns["episode_id"].astype(np.uint64),
                    columns["step"].astype(np.int64),
                    observation.astype(np.float32, copy=False),
                    mask.astype(np.bool_, copy=False),
                    columns["reward"].astype(np.float32),
                    columns["terminated"],
                    columns["truncated"],
                    timestamp,
                )
            elif role == "action":
                agent_type = self.spec[type_name]
                self._check_strings(topic, columns, "agent_id", robots)
                action = columns["action"].astype(np.int64)
                bad = (action < 0) | (action >= agent_type.n_actions)
                if np.any(bad):
                    row = int(np.flatnonzero(bad)[0])
                    raise BagContentError(
                        f"bag {str(self.path)!r}, topic {topic[row]!r}, field 'action': value {int(action[row])!r} is "
                        f"outside the {agent_type.n_actions} actions of type {agent_type.name!r}; the bag is from "
                        f"another team or scenario"
                    )
                agent = np.repeat(np.array([agent_index[_topic_role(c.topic)[1]] for c in members], np.int64), sizes)
                actions.append(
                    ActionRows(
                        agent,
                        columns["episode_id"].astype(np.uint64),
                        columns["step"].astype(np.int64),
                        action,
                        columns["fallback"],
                        timestamp,
                    )
                )
            else:
                if self.scenario is not None:
                    self._check_strings(topic, columns, "scenario", self.scenario)
                episodes = EpisodeRows(
                    columns["scenario"],
                    columns["episode_id"].astype(np.uint64),
                    columns["length"].astype(np.int64),
                    columns["won"],
                    columns["episode_return"].astype(np.float32),
                    columns["missing_actions"].astype(np.int64),
                    columns["done"],
                    timestamp,
                )
        return Window(observations, _concat(actions, _empty_actions()), episodes, end_time, len(datas))

    def _check_strings(
        self, topic: npt.NDArray[np.object_], columns: Columns, name: str, expected: str | npt.NDArray[np.object_]
    ) -> None:
        values = columns[name]
        bad = values != expected
        if np.any(bad):
            row = int(np.flatnonzero(bad)[0])
            wanted = expected if isinstance(expected, str) else expected[row]
            hint = (
                "the bag is from another scenario; give a run trained on it (or name its scenario)"
                if name in ("scenario", "agent_type")
                else "the topic and the message disagree; the bag is damaged"
            )
            raise BagContentError(
                f"bag {str(self.path)!r}, topic {topic[row]!r}, field {name!r}: {values[row]!r} where {wanted!r} is "
                f"expected; {hint}"
            )

    def _matrix(
        self, topic: npt.NDArray[np.object_], columns: Columns, name: str, width: int, *, type_name: str, rule: str
    ) -> npt.NDArray[Any]:
        values = columns[name]
        if values.dtype == object:
            lengths = np.array([len(v) for v in values])
        else:
            lengths = np.full(len(values), values.shape[1])
        bad = lengths != width
        if np.any(bad):
            row = int(np.flatnonzero(bad)[0])
            raise BagContentError(
                f"bag {str(self.path)!r}, topic {topic[row]!r}, field {name!r}: length {int(lengths[row])!r} where "
                f"type {type_name!r} of the run has {rule}={width}; the bag is from another scenario or team"
            )
        return values
