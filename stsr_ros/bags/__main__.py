"""``python -m stsr_ros.bags``: repair a bag a killed recorder left, or summarise a team bag.

python -m stsr_ros.bags repair BAG
python -m stsr_ros.bags info BAG
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from contextlib import closing
from pathlib import Path

from stsr_ros.bags.errors import BagError
from stsr_ros.bags.integrity import scan_mcap
from stsr_ros.bags.reader import classify_topics, open_reader
from stsr_ros.bags.repair import RepairReport, repair_bag


def _print_repair(bag: Path, report: RepairReport) -> None:
    if report.already_complete:
        print(f"{bag}: complete and readable ({report.messages} messages); nothing to do")
        return
    print(
        f"{bag}: recovered {report.messages} messages on {len(report.topics)} topics "
        f"({report.storage}); {report.discarded_bytes} bytes of an unfinished record discarded; "
        f"the damaged file is kept as {report.damaged_copy}"
    )
    for damage in report.damaged_chunks:
        print(
            f"  dropped the chunk at byte offset {damage.offset} ({damage.reason}): its messages logged "
            f"{damage.start_time}..{damage.end_time} ns are lost"
        )
    if report.unverified_chunks:
        print(f"  {report.unverified_chunks} chunks carry no CRC and were kept unchecked")
    if report.damaged_records:
        print(f"  {report.damaged_records} unreadable records outside chunks were left out")


def _print_info(bag: Path) -> None:
    with closing(open_reader(bag)) as reader:
        topics = classify_topics(bag, reader.connections)
        print(f"{bag}: {reader.message_count} messages, {reader.duration / 1e9:.1f} s")
        print(f"  robots: {sorted(topics.observation)}")
        for connection in reader.connections:
            print(f"  {connection.topic:40s} {connection.msgtype:36s} {connection.msgcount}")
    for storage_file in sorted(bag.glob("*.mcap")) if bag.is_dir() else [bag] if bag.suffix == ".mcap" else []:
        scan = scan_mcap(storage_file)
        for damage in scan.damaged:
            print(
                f"  DAMAGED: {storage_file.name} chunk at byte offset {damage.offset} ({damage.reason}); run "
                f"`python -m stsr_ros.bags repair {bag}`"
            )
        if scan.data_crc_ok is False:
            print(
                f"  DAMAGED: {storage_file.name} data section fails its CRC; run `python -m stsr_ros.bags repair {bag}`"
            )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stsr_ros.bags", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    repair = commands.add_parser("repair", help="recover the complete part of a bag whose recorder was killed")
    repair.add_argument("bag", type=Path)
    info = commands.add_parser("info", help="topics and message counts of a bag, by team role")
    info.add_argument("bag", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "repair":
            _print_repair(args.bag, repair_bag(args.bag))
        else:
            _print_info(args.bag)
    except BagError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
