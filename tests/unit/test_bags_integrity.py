"""Damaged bags: a changed byte is refused (mcap CRCs) or repaired by dropping what it touched, never read silently."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from binascii import crc32
from pathlib import Path

import numpy as np
import pytest

from stsr_ros.bags import BagError, BagFormatError, TeamBag, TeamBagWriter, repair_bag
from stsr_ros.bags.integrity import scan_mcap
from tests.unit.test_bags_read import SPEC, write_team_bag

ROOT = Path(__file__).resolve().parents[2]


def read_all(bag: Path) -> list[tuple[str, int, int, int, bytes]]:
    """Every decoded row of the bag as (kind, agent, episode, step, values), for an exact comparison."""
    rows: list[tuple[str, int, int, int, bytes]] = []
    for window in TeamBag(bag, SPEC, scenario="tiny").windows():
        a = window.actions
        rows += [
            ("action", int(g), int(e), int(s), int(v).to_bytes(8, "little"))
            for g, e, s, v in zip(a.agent, a.episode_id, a.step, a.action, strict=True)
        ]
        for table in window.observations.values():
            rows += [
                ("observation", int(g), int(e), int(s), o.tobytes() + m.tobytes())
                for g, e, s, o, m in zip(
                    table.agent, table.episode_id, table.step, table.observation, table.action_mask, strict=True
                )
            ]
    return sorted(rows)


def write_chunked_bag(path: Path, episodes: int = 6) -> None:
    """A bag of ``episodes`` chunks (one per episode): damage in one chunk must not cost the others."""
    with TeamBagWriter(path, SPEC, "tiny") as writer:
        time_ns = 10**9
        for episode in range(episodes):
            for step in range(5):
                for agent in SPEC.agent_names:
                    writer.observation(
                        time_ns,
                        agent,
                        episode_id=episode,
                        step=step,
                        observation=np.full(SPEC.type_of(agent).obs_size, 100 * episode + step, np.float32),
                        action_mask=np.ones(SPEC.type_of(agent).n_actions, bool),
                        reward=0.0,
                        terminated=step == 4,
                        truncated=False,
                    )
                    writer.action(time_ns + 1000, agent, episode_id=episode, step=step, action=step % 2)
                time_ns += 50_000_000
            writer.episode(
                time_ns, episode_id=episode, length=4, won=True, episode_return=1.0, missing_actions=0, done=True
            )
            writer.writer.flush()  # closes the chunk


def test_flipped_bytes_are_refused_or_change_nothing(tmp_path: Path) -> None:
    # Before the CRCs were written and checked, 20 of 30 such trials changed or lost a message silently.
    write_team_bag(tmp_path / "clean", episodes=8)
    reference = read_all(tmp_path / "clean")
    rng = np.random.default_rng(13)
    outcomes = {"refused": 0, "unchanged": 0}
    messages: list[str] = []
    for trial in range(30):
        bag = tmp_path / f"trial_{trial}"
        shutil.copytree(tmp_path / "clean", bag)
        storage = bag / "clean.mcap"
        data = bytearray(storage.read_bytes())
        for offset in rng.integers(8, len(data) - 8, 4):
            data[offset] ^= int(rng.integers(1, 256))
        storage.write_bytes(bytes(data))
        try:
            rows = read_all(bag)
        except BagError as error:
            messages.append(str(error))
            outcomes["refused"] += 1
        else:
            assert rows == reference, f"trial {trial}: a damaged bag was read with changed messages"
            outcomes["unchanged"] += 1
    assert all(str(tmp_path / "trial_") in m for m in messages)  # every refusal names the bag
    assert outcomes["refused"] >= 20  # almost every byte of a team bag is message data inside a CRC'd chunk


def _damage_chunk(storage: Path, index: int) -> int:
    """Flip one byte in the middle of the records of chunk ``index``; returns the chunk's offset."""
    data = bytearray(storage.read_bytes())
    position, seen = 8, -1
    while True:
        op, length = data[position], int.from_bytes(data[position + 1 : position + 9], "little")
        if op == 0x06:
            seen += 1
            if seen == index:
                data[position + 9 + length // 2] ^= 0x40
                storage.write_bytes(bytes(data))
                return position
        position += 9 + length


def test_damaged_chunk_is_named_and_repair_drops_only_it(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_chunked_bag(bag)
    reference = read_all(bag)
    offset = _damage_chunk(bag / "bag.mcap", 2)
    with pytest.raises(
        BagFormatError,
        match=rf"bag '{bag}': reading failed .*Chunk checksum mismatch.*'bag.mcap': "
        rf"chunk at byte offset {offset} .*python -m stsr_ros.bags repair {bag}",
    ):
        read_all(bag)

    info = subprocess.run(
        [sys.executable, "-m", "stsr_ros.bags", "info", str(bag)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        check=False,
        timeout=60,
    )
    assert info.returncode == 0, info.stderr
    assert f"DAMAGED: bag.mcap chunk at byte offset {offset}" in info.stdout

    report = repair_bag(bag)
    assert [d.offset for d in report.damaged_chunks] == [offset]
    assert report.unverified_chunks == 0
    # Episode 2 was in that chunk: it is gone, everything else is read exactly as written.
    assert read_all(bag) == [row for row in reference if row[2] != 2]
    assert not scan_mcap(bag / "bag.mcap").damaged


def test_damaged_summary_is_refused_before_reading(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_chunked_bag(bag)
    storage = bag / "bag.mcap"
    data = bytearray(storage.read_bytes())
    data[-60] ^= 0x01  # inside the summary (statistics and summary offsets precede the 37-byte footer)
    storage.write_bytes(bytes(data))
    with pytest.raises(
        BagFormatError,
        match=rf"bag file '{storage}': the summary section .* fails its CRC check.*"
        rf"repair {bag}",
    ):
        TeamBag(bag, SPEC)
    assert repair_bag(bag).messages == len(read_all(bag)) + 6  # rebuilt from the intact chunks, + /episode


def test_info_on_an_unrepaired_bag_says_what_to_do(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    write_chunked_bag(bag)
    (bag / "metadata.yaml").unlink()  # what a killed recorder leaves
    result = subprocess.run(
        [sys.executable, "-m", "stsr_ros.bags", "info", str(bag)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        check=False,
        timeout=60,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "has no metadata.yaml" in result.stderr
    assert f"python -m stsr_ros.bags repair {bag}" in result.stderr


def test_damaged_sqlite_database_is_a_format_error(tmp_path: Path) -> None:
    # sqlite3 stores no checksums: damage that breaks its structure or names is refused with the bag named (it
    # raised UnicodeDecodeError from rosbags before); a change inside a message's bytes cannot be detected.
    write_team_bag(tmp_path / "clean", storage="sqlite3", episodes=8)
    rng = np.random.default_rng(7)
    refused: list[str] = []
    for trial in range(20):
        bag = tmp_path / f"trial_{trial}"
        shutil.copytree(tmp_path / "clean", bag)
        storage = bag / "clean.db3"
        data = bytearray(storage.read_bytes())
        for offset in rng.integers(0, len(data), 4):
            data[offset] ^= 0xFF
        storage.write_bytes(bytes(data))
        try:
            read_all(bag)
        except BagError as error:
            refused.append(str(error))
    assert len(refused) >= 10
    assert all(str(tmp_path / "trial_") in m for m in refused)


def test_data_section_crc_is_checked_where_present(tmp_path: Path) -> None:
    # rosbags stores no data-section CRC (0: absent); other writers may. Store one, then damage a byte outside any
    # chunk (the header record's library string), which only that CRC covers.
    bag = tmp_path / "bag"
    write_chunked_bag(bag, episodes=2)
    storage = bag / "bag.mcap"
    data = bytearray(storage.read_bytes())
    position = 8
    while data[position] != 0x0F:  # Data End
        position += 9 + int.from_bytes(data[position + 1 : position + 9], "little")
    data[position + 9 : position + 13] = crc32(bytes(data[:position])).to_bytes(4, "little")
    storage.write_bytes(bytes(data))
    assert scan_mcap(storage).data_crc_ok is True
    data[8 + 9 + 8 + 4 + 2] ^= 0x20  # inside the header record's library string ("rosbags-...")
    storage.write_bytes(bytes(data))
    assert scan_mcap(storage).data_crc_ok is False
    info = subprocess.run(
        [sys.executable, "-m", "stsr_ros.bags", "info", str(bag)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        check=False,
        timeout=60,
    )
    assert "DAMAGED: bag.mcap data section fails its CRC" in info.stdout + info.stderr, info.stdout + info.stderr
