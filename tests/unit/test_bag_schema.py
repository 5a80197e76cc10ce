"""stsr_ros.bag_schema: the typestore comes from the .msg files, and bags with other definitions are refused."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from stsr_ros import bag_schema
from stsr_ros.bag_schema import check_bag, check_bag_definitions, msg_definition_dir, stsr_typestore
from stsr_ros.errors import MessageDefinitionError

REPO = Path(__file__).resolve().parents[2]
SOURCE_MSG_DIR = REPO / "msg_schemas" / "msg"

# The field contract of docs/ARCHITECTURE.md and the deployment issues.
EXPECTED_FIELDS = {
    "AgentObservation": [
        "header",
        "agent_id",
        "agent_type",
        "episode_id",
        "step",
        "observation",
        "action_mask",
        "reward",
        "terminated",
        "truncated",
    ],
    "AgentAction": ["header", "agent_id", "episode_id", "step", "action", "fallback"],
    "EpisodeStatus": ["header", "scenario", "episode_id", "length", "won", "episode_return", "missing_actions", "done"],
    "AgentDiagnostics": ["header", "agent_id", "counter_names", "counter_values", "last_error"],
}


def installed_prefix(root: Path, msg_dir: Path) -> Path:
    """A fake ament prefix at ``root`` that holds stsr_msgs with the .msg files of ``msg_dir``."""
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / "stsr_msgs").touch()
    shutil.copytree(msg_dir, root / "share" / "stsr_msgs" / "msg")
    return root


def test_typestore_holds_the_four_types_with_the_contract_fields() -> None:
    typestore = stsr_typestore(SOURCE_MSG_DIR)
    for name, expected in EXPECTED_FIELDS.items():
        _, fields = typestore.fielddefs[f"stsr_msgs/msg/{name}"]
        assert [field for field, _ in fields] == expected


def test_typestore_is_jazzy_plus_ours() -> None:
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    ours = stsr_typestore(SOURCE_MSG_DIR)
    assert set(ours.fielddefs) - set(jazzy.fielddefs) == {f"stsr_msgs/msg/{name}" for name in EXPECTED_FIELDS}


def test_installed_definitions_win_over_the_checkout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    prefix = installed_prefix(tmp_path / "prefix", SOURCE_MSG_DIR)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert msg_definition_dir() == prefix / "share" / "stsr_msgs" / "msg"


def test_a_prefix_without_the_index_marker_is_not_an_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    prefix = installed_prefix(tmp_path / "prefix", SOURCE_MSG_DIR)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "stsr_msgs").unlink()
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "empty"))
    assert msg_definition_dir() == SOURCE_MSG_DIR


def test_no_definitions_anywhere_names_what_was_searched(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "empty"))
    monkeypatch.setattr(bag_schema, "_SOURCE_MSG_DIR", tmp_path / "no_checkout")
    with pytest.raises(MessageDefinitionError, match=r"AgentObservation\.msg.*no_checkout.*make install"):
        msg_definition_dir()


@pytest.mark.skipif(
    not (Path(sys.prefix) / "share" / "stsr_msgs" / "msg").is_dir(), reason="stsr_msgs is not installed in this env"
)
def test_type_hashes_equal_the_ones_rosidl_generated() -> None:
    # rosidl writes the RIHS01 hash of each type next to its .msg; ros2 bag record stores that hash in bags.
    typestore = stsr_typestore()
    share = Path(sys.prefix) / "share" / "stsr_msgs" / "msg"
    for name in EXPECTED_FIELDS:
        description = json.loads((share / f"{name}.json").read_text())
        (ours,) = [h for h in description["type_hashes"] if h["type_name"] == f"stsr_msgs/msg/{name}"]
        assert typestore.hash_rihs01(f"stsr_msgs/msg/{name}") == ours["hash_string"]


def write_action_bag(path: Path, msgdef: str | None = None, rihs01: str | None = None) -> None:
    typestore = stsr_typestore(SOURCE_MSG_DIR)
    typename = "stsr_msgs/msg/AgentAction"
    types = typestore.types
    action = types[typename](
        header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id=""),
        agent_id="stalker_0",
        episode_id=np.uint64(3),
        step=4,
        action=5,
        fallback=False,
    )
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        if msgdef is None:
            connection = writer.add_connection("/stalker_0/action", typename, typestore=typestore)
        else:
            connection = writer.add_connection("/stalker_0/action", typename, msgdef=msgdef, rihs01=rihs01)
        writer.write(connection, 10, typestore.serialize_cdr(action, typename))


def test_a_bag_written_with_our_typestore_passes(tmp_path: Path) -> None:
    write_action_bag(tmp_path / "bag")
    check_bag(tmp_path / "bag")


def test_a_bag_with_a_changed_field_type_is_refused(tmp_path: Path) -> None:
    # The same message as recorded by an older stsr_msgs whose action was an int64.
    old_text = (SOURCE_MSG_DIR / "AgentAction.msg").read_text().replace("int32 action", "int64 action")
    old_store = get_typestore(Stores.ROS2_JAZZY)
    old_store.register(get_types_from_msg(old_text, "stsr_msgs/msg/AgentAction"))
    msgdef, _ = old_store.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)
    write_action_bag(tmp_path / "bag", msgdef=msgdef, rihs01=old_store.hash_rihs01("stsr_msgs/msg/AgentAction"))
    with pytest.raises(MessageDefinitionError, match=r"'/stalker_0/action'.*'stsr_msgs/msg/AgentAction'.*\['action'\]"):
        check_bag(tmp_path / "bag")


def test_a_bag_with_a_renamed_field_is_refused(tmp_path: Path) -> None:
    old_text = (SOURCE_MSG_DIR / "AgentAction.msg").read_text().replace("bool fallback", "bool substituted")
    old_store = get_typestore(Stores.ROS2_JAZZY)
    old_store.register(get_types_from_msg(old_text, "stsr_msgs/msg/AgentAction"))
    msgdef, _ = old_store.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)
    write_action_bag(tmp_path / "bag", msgdef=msgdef, rihs01=old_store.hash_rihs01("stsr_msgs/msg/AgentAction"))
    with pytest.raises(MessageDefinitionError, match=r"AgentAction.*'substituted'.*'fallback'"):
        check_bag(tmp_path / "bag")


def test_a_matching_definition_with_a_foreign_hash_is_refused() -> None:
    typestore = stsr_typestore(SOURCE_MSG_DIR)
    msgdef, _ = typestore.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)
    connection = Connection(
        id=1,
        topic="/stalker_0/action",
        msgtype="stsr_msgs/msg/AgentAction",
        msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
        digest="RIHS01_" + "0" * 64,
        msgcount=0,
        ext=ConnectionExtRosbag2("cdr", []),
        owner=None,
    )
    with pytest.raises(MessageDefinitionError, match=r"type hash of 'stsr_msgs/msg/AgentAction' is 'RIHS01_0+'"):
        check_bag_definitions([connection], typestore)
    check_bag_definitions([connection._replace(digest=typestore.hash_rihs01(connection.msgtype))], typestore)


def test_an_inconsistent_bag_is_refused_on_open(tmp_path: Path) -> None:
    typestore = stsr_typestore(SOURCE_MSG_DIR)
    msgdef, _ = typestore.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)
    write_action_bag(tmp_path / "bag", msgdef=msgdef, rihs01="RIHS01_" + "0" * 64)
    with pytest.raises(MessageDefinitionError, match=r"bag '.*bag' cannot be read: .*AgentAction.*hash mismatch"):
        check_bag(tmp_path / "bag")


def test_ros2_bag_record_style_definitions_with_comments_pass(tmp_path: Path) -> None:
    # ros2 bag record stores the .msg text as written (comments included) followed by the nested definitions.
    typestore = stsr_typestore(SOURCE_MSG_DIR)
    _, nested = typestore.generate_msgdef("stsr_msgs/msg/AgentAction", ros_version=2)[0].split("=" * 80, 1)
    msgdef = (SOURCE_MSG_DIR / "AgentAction.msg").read_text() + "=" * 80 + nested
    write_action_bag(tmp_path / "bag", msgdef=msgdef, rihs01=typestore.hash_rihs01("stsr_msgs/msg/AgentAction"))
    check_bag(tmp_path / "bag")
