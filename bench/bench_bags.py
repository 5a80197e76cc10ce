"""Bags: transitions rebuilt per second against rosbags' raw read of the same bag, and recorder loss under load.

    python bench/bench_bags.py            # both parts, writes bench/results/bags.json
    python bench/bench_bags.py --no-recorder

Rebuild: a bag of the largest built-in team (27m_vs_30m: 27 observations + 27 actions per step) is written from
simulator rollouts, then read twice in alternation, best of ``--repeats``: (a) rosbags' raw read, iterating every
message's bytes and doing nothing else, the floor any reader pays; (b) the full rebuild (decode with the bag's
definitions, checks, matching by agent/episode/step). The figure is (b)'s rate over (a)'s on the same bag.

Recorder: a publisher process sends the team's topics at 1x, 2x and 5x the rate of 27m_vs_30m at 20 Hz (54 x 20 =
1080 messages/s) while the recorder node records them; loss = 1 - recorded / sent. Needs rclpy and stsr_msgs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rosbags.rosbag2 import Reader  # noqa: E402

from sim_node.core import SkirmishCore  # noqa: E402
from stsr_ros.bags.transitions import TransitionStats, iter_transitions  # noqa: E402
from tests.helpers.bag_rollouts import write_rollout_bag  # noqa: E402

SCENARIO = "27m_vs_30m"
TEAM_RATE_HZ = 20.0


def raw_read(bag: Path) -> int:
    count = 0
    with Reader(bag) as reader:
        for _connection, _timestamp, _data in reader.messages():
            count += 1
    return count


def rebuild(bag: Path) -> tuple[int, TransitionStats]:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    stats = TransitionStats()
    count = 0
    for _, batch in iter_transitions([bag], spec, scenario=SCENARIO, stats=stats):
        count += len(batch)
    return count, stats


def bench_rebuild(work: Path, episodes: int, repeats: int) -> dict[str, object]:
    results: dict[str, object] = {}
    for storage in ("mcap", "sqlite3"):
        bag = work / f"team_{storage}"
        steps = write_rollout_bag(bag, SCENARIO, episodes=episodes, seed=0, storage=storage)
        raw_times, rebuild_times = [], []
        messages = transitions = 0
        stats = TransitionStats()
        for _ in range(repeats):
            start = time.perf_counter()
            messages = raw_read(bag)
            raw_times.append(time.perf_counter() - start)
            start = time.perf_counter()
            transitions, stats = rebuild(bag)
            rebuild_times.append(time.perf_counter() - start)
        raw_s, rebuild_s = min(raw_times), min(rebuild_times)
        results[storage] = {
            "steps": steps,
            "messages": messages,
            "transitions": transitions,
            "dropped": stats.total_dropped,
            "raw_read_s": round(raw_s, 4),
            "rebuild_s": round(rebuild_s, 4),
            "raw_messages_per_s": round(messages / raw_s),
            "rebuild_messages_per_s": round(messages / rebuild_s),
            "transitions_per_s": round(transitions / rebuild_s),
            "rebuild_over_raw": round(raw_s / rebuild_s, 3),
        }
        print(
            f"{storage}: {messages} messages, {transitions} transitions; raw {messages / raw_s:,.0f} msg/s, "
            f"rebuild {messages / rebuild_s:,.0f} msg/s = {transitions / rebuild_s:,.0f} transitions/s; "
            f"ratio {raw_s / rebuild_s:.2f}x raw",
            flush=True,
        )
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=40, help="27m_vs_30m episodes in the rebuild bag")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-recorder", action="store_true", help="skip the recorder part (no ROS needed)")
    parser.add_argument("--seconds", type=float, default=4.0, help="publishing time per recorder rate")
    parser.add_argument("--output", type=Path, default=ROOT / "bench" / "results" / "bags.json")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    try:
        result: dict[str, object] = {
            "command": "python bench/bench_bags.py" + (" --no-recorder" if args.no_recorder else ""),
            "machine": f"{platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}",
            "scenario": SCENARIO,
            "rebuild": bench_rebuild(work, args.episodes, args.repeats),
        }
        if not args.no_recorder:
            result["recorder"] = bench_recorder(work, args.seconds)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    previous = json.loads(args.output.read_text()) if args.output.exists() else {}
    if args.no_recorder and "recorder" in previous:
        result["recorder"] = previous["recorder"]
    tmp = args.output.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(args.output)
    print(f"wrote {args.output}")
    return 0


def record_under_load(
    work: Path, name: str, rate_hz: float, seconds: float, *, storage: str = "mcap", domain: int = 61
) -> dict[str, object]:
    """Run recorder + load publisher (separate processes, loopback DDS); stop the recorder with SIGINT; count."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(ROOT))
    bag = work / name
    count_file = work / f"{name}.json"
    recorder = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "stsr_ros.recorder_node",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            f"storage:={storage}",
        ],
        env=env,
    )
    try:
        publisher = subprocess.run(
            [
                sys.executable,
                "-m",
                "tests.helpers.load_publisher",
                "--scenario",
                SCENARIO,
                "--rate-hz",
                str(rate_hz),
                "--seconds",
                str(seconds),
                "--count-file",
                str(count_file),
            ],
            env=env,
            timeout=seconds + 60,
            check=True,
        )
        _ = publisher
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
    sent = json.loads(count_file.read_text())
    with Reader(bag) as reader:
        recorded = reader.message_count
    return {
        "rate_hz": rate_hz,
        "messages_per_s": round(sent["sent"] / sent["elapsed_s"]),
        "sent": sent["sent"],
        "recorded": recorded,
        "loss": round(1.0 - recorded / sent["sent"], 5),
        "recorder_exit_code": recorder.returncode,
    }


def bench_recorder(work: Path, seconds: float) -> dict[str, object]:
    results: dict[str, object] = {}
    for factor in (1, 2, 5):
        result = record_under_load(work, f"load_{factor}x", TEAM_RATE_HZ * factor, seconds)
        results[f"{factor}x"] = result
        print(
            f"recorder at {factor}x ({result['messages_per_s']} msg/s): sent {result['sent']}, recorded "
            f"{result['recorded']}, loss {result['loss']:.2%}",
            flush=True,
        )
    return results


if __name__ == "__main__":
    sys.exit(main())
