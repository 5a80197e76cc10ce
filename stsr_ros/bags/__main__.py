"""``python -m stsr_ros.bags``: repair a bag a killed recorder left, or summarise a team bag.

    python -m stsr_ros.bags repair BAG
    python -m stsr_ros.bags info BAG
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rosbags.rosbag2 import Reader

from stsr_ros.bags.errors import BagError
from stsr_ros.bags.reader import classify_topics
from stsr_ros.bags.repair import repair_bag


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
            report = repair_bag(args.bag)
            if report.already_complete:
                print(f"{args.bag}: complete and readable ({report.messages} messages); nothing to do")
            else:
                print(f"{args.bag}: recovered {report.messages} messages on {len(report.topics)} topics "
                      f"({report.storage}); {report.discarded_bytes} bytes of an unfinished record discarded; "
                      f"the damaged file is kept as {report.damaged_copy}")
        else:
            with Reader(args.bag) as reader:
                topics = classify_topics(args.bag, reader.connections)
                print(f"{args.bag}: {reader.message_count} messages, {reader.duration / 1e9:.1f} s")
                print(f"  robots: {sorted(topics.observation)}")
                for connection in reader.connections:
                    print(f"  {connection.topic:40s} {connection.msgtype:36s} {connection.msgcount}")
    except BagError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
