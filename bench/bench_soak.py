"""Soak: a 27-robot team (27m_vs_30m) with the simulator at 10 Hz and the recorder, for ``--minutes``; RSS growth of
every process, missed actions and bag completeness (issue 13; target: RSS growth < 5 %, 0 recorder loss).

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=110 python bench/bench_soak.py [--minutes 30] [--export DIR]

The team runs as deployed: ``python -m stsr_ros.team --with-sim --with-recorder BAG`` (one agent process per robot,
the simulator node, the recorder, supervised by the launcher). Without ``--export`` the robots run untrained type
policies exported here (a policy's weights do not change what a process allocates). The simulator is given far more
episodes than fit; once ``--minutes`` have passed since its first step, the benchmark waits for the next episode end
(the simulator's log line), lets the next episode run ``--settle-s``, and stops the team with SIGINT, as Ctrl-C would.

Measured:
- RSS (``/proc/<pid>/status`` VmRSS) of the launcher and each child every ``--sample-s``; growth per process is its
  last sample against its first sample after ``--warmup-s`` (counted from the first step). A restarted process is
  reported with its restarts; its growth is measured on its last incarnation.
- Missed actions: the simulator's summary (printed at its exit, interrupted or not) and its per-step trace.
- Bag completeness, over the episodes the simulator finished (the one the stop cut is left out): every observation it
  published (robots x (length + 1) per episode), every action it accepted and every /episode status, looked up in the
  bag (``stsr_ros.bags.TeamBag``); and the recorder's own message count against the bag's.

Writes bench/results/soak.json. The figures are those of one machine at one time: on a shared machine the missed
actions say as much about the other load as about the team.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).parent / "results" / "soak.json"
SCENARIO = "27m_vs_30m"
"""The team of the issue's target; ``--scenario`` runs another (a small one to try the benchmark out)."""
TARGET_RSS_GROWTH_PERCENT = 5.0
_STARTED = re.compile(r"\[team\] started (?P<name>.+?) \(pid (?P<pid>\d+)\)")
_EPISODE_END = re.compile(r"\[sim\]: episode \d+ \(seed")
_SUMMARY = re.compile(r"^sim summary(?: \(interrupted\))?: (?P<json>\{.*\})$", re.MULTILINE)
_CLOSED = re.compile(r"closed bag (?P<bag>\S+) after (?P<n>\d+) messages")


@dataclass
class ProcessTrack:
    """The RSS samples of one team member (agent, simulator, recorder, launcher) across its incarnations."""

    name: str
    pids: list[int] = field(default_factory=list)
    samples: list[tuple[float, int, float]] = field(default_factory=list)
    """(seconds since the first step, pid, RSS in MB)."""

    def growth(self, warmup_s: float) -> dict[str, Any]:
        last_pid = self.pids[-1]
        own = [(t, rss) for t, pid, rss in self.samples if pid == last_pid]
        settled = [(t, rss) for t, rss in own if t >= warmup_s] or own[-1:]
        if not settled:
            return {"name": self.name, "restarts": len(self.pids) - 1, "samples": 0}
        (t0, first), (t1, last) = settled[0], settled[-1]
        return {
            "name": self.name,
            "restarts": len(self.pids) - 1,
            "samples": len(settled),
            "first_s": round(t0, 1),
            "last_s": round(t1, 1),
            "rss_first_mb": round(first, 2),
            "rss_last_mb": round(last, 2),
            "rss_max_mb": round(max(rss for _, rss in settled), 2),
            "growth_percent": round(100.0 * (last - first) / first, 2),
        }


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    return None  # a zombie has no VmRSS line


def export_untrained(out: Path, scenario: str) -> Path:
    """Type policies of a freshly initialised STSR network for the scenario's team, exported for the robots."""
    import torch

    from sim_node.core import SkirmishCore
    from stsr_train.config import NetworkConfig
    from stsr_train.method.networks import AgentNetwork
    from stsr_train.robots.export import export_type_policies

    spec = SkirmishCore(scenario, num_worlds=1).spec
    torch.manual_seed(0)
    config = NetworkConfig()
    network = AgentNetwork(spec, "type", True, config).eval()
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    return export_type_policies(
        policies, spec, config.hidden_size, out, source_run="bench_soak (untrained)", source_step=0, scenario=scenario
    )


def _trace(path: Path) -> list[dict[str, Any]]:
    lines = path.read_text().splitlines() if path.exists() else []
    if lines and not lines[-1].endswith("}"):
        lines = lines[:-1]  # a line cut by the stop
    return [json.loads(line) for line in lines]


def _bag_parts(bag: Path) -> list[Path]:
    """The first bag and those of the recorder's restarts (BAG.1, BAG.2, ...: stsr_ros.team.recorder_bag)."""
    parts, n = [bag] if bag.exists() else [], 1
    while Path(f"{bag}.{n}").exists():
        parts.append(Path(f"{bag}.{n}"))
        n += 1
    return parts


def bag_completeness(bag: Path, scenario: str, trace: list[dict[str, Any]], recorder_log: str) -> dict[str, Any]:
    """What the simulator published (and accepted) in its finished episodes against what the bag holds."""
    from sim_node.core import SkirmishCore
    from stsr_ros.bags import TeamBag
    from stsr_ros.bags.reader import open_reader

    spec = SkirmishCore(scenario, num_worlds=1).spec
    names = list(spec.agent_names)
    observed: set[tuple[int, int, int]] = set()
    acted: set[tuple[int, int, int]] = set()
    statuses: set[int] = set()
    in_bags, notes = 0, []
    for part in _bag_parts(bag):
        if not (part / "metadata.yaml").exists():
            notes.append(f"{part.name} was not closed (a killed recorder); repaired before reading")
            from stsr_ros.bags import repair_bag

            repair_bag(part)
        for window in TeamBag(part, spec, scenario=scenario, require_episode_topic=True).windows():
            for rows in window.observations.values():
                observed.update(zip(rows.agent.tolist(), rows.episode_id.tolist(), rows.step.tolist(), strict=True))
            a = window.actions
            acted.update(zip(a.agent.tolist(), a.episode_id.tolist(), a.step.tolist(), strict=True))
            statuses.update(window.episodes.episode_id.tolist())
        with closing(open_reader(part)) as reader:
            in_bags += reader.message_count
    finished = {int(line["episode"]): int(line["length"]) for line in trace if line.get("done")}
    expected_obs = {(a, ep, s) for ep, length in finished.items() for a in range(len(names)) for s in range(length + 1)}
    expected_actions = {
        (names.index(agent), int(line["episode"]), int(line["step"]))
        for line in trace
        if "actions" in line and int(line["episode"]) in finished
        for agent in line["actions"]
        if agent not in line["missing"]
    }
    counted = sum(int(m["n"]) for m in _CLOSED.finditer(recorder_log))
    missing = (len(expected_obs - observed), len(expected_actions - acted), len(set(finished) - statuses))
    return {
        "bags": [p.name for p in _bag_parts(bag)],
        "notes": notes,
        "episodes_judged": len(finished),
        "observations_published": len(expected_obs),
        "observations_missing_from_bag": missing[0],
        "actions_accepted_by_sim": len(expected_actions),
        "actions_missing_from_bag": missing[1],
        "episode_statuses_published": len(finished),
        "episode_statuses_missing_from_bag": missing[2],
        "recorder_counted_messages": counted,
        "messages_in_bags": in_bags,
        "recorder_loss": sum(missing) + abs(counted - in_bags),
    }


def _stop(team: subprocess.Popen[bytes], grace_s: float) -> int:
    """SIGINT to the launcher (it stops its children in order); SIGKILL to the whole group if that hangs."""
    if team.poll() is None:
        team.send_signal(signal.SIGINT)
        try:
            return team.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(team.pid, signal.SIGKILL)
    return team.wait()


def soak(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    export = Path(args.export) if args.export else export_untrained(work / "export", args.scenario)
    bag, trace_path, summary_path = work / "bag", work / "trace.jsonl", work / "summary.json"
    out_path, err_path = work / "team.stdout", work / "team.stderr"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    command = [
        sys.executable,
        "-m",
        "stsr_ros.team",
        "--export",
        str(export),
        "--scenario",
        args.scenario,
        "--with-sim",
        "--with-recorder",
        str(bag),
        "--episodes",
        "1000000",
        "--seed",
        str(args.seed),
        "--step-period-s",
        "0.1",
        "--step-timeout-s",
        str(args.step_timeout_s),
        "--start-timeout-s",
        "300",
        "--trace-file",
        str(trace_path),
        "--summary-file",
        str(summary_path),
    ]
    tracks: dict[str, ProcessTrack] = {}
    with out_path.open("wb") as out, err_path.open("wb") as err:
        team = subprocess.Popen(command, stdout=out, stderr=err, env=env, start_new_session=True)
        tracks["launcher"] = ProcessTrack("launcher", [team.pid])
        launched = time.monotonic()
        first_step: float | None = None
        stop_after_episodes: int | None = None
        stop_at: float | None = None
        try:
            while team.poll() is None:
                log = err_path.read_text(errors="replace")
                for match in _STARTED.finditer(log):
                    track = tracks.setdefault(match["name"], ProcessTrack(match["name"]))
                    if int(match["pid"]) not in track.pids:
                        track.pids.append(int(match["pid"]))
                now = time.monotonic()
                if first_step is None:
                    if trace_path.exists() and trace_path.stat().st_size > 0:
                        first_step = now
                    elif now - launched > 360:
                        raise RuntimeError(f"the simulator took no step within 360 s:\n{log[-3000:]}")
                if first_step is not None:
                    for track in tracks.values():
                        rss = _rss_mb(track.pids[-1])
                        if rss is not None:
                            track.samples.append((now - first_step, track.pids[-1], rss))
                    episodes_done = len(_EPISODE_END.findall(log))
                    if stop_after_episodes is None and now - first_step >= args.minutes * 60:
                        stop_after_episodes = episodes_done + 1
                    if stop_after_episodes is not None and stop_at is None and episodes_done >= stop_after_episodes:
                        stop_at = now + args.settle_s
                    if stop_at is not None and now >= stop_at:
                        break
                time.sleep(args.sample_s if stop_after_episodes is None else 0.2)
            ended = time.monotonic()
            code = _stop(team, grace_s=60.0)
        except BaseException:
            _stop(team, grace_s=20.0)
            raise
    stdout, stderr = out_path.read_text(errors="replace"), err_path.read_text(errors="replace")
    summaries = list(_SUMMARY.finditer(stdout))
    if not summaries:
        raise RuntimeError(f"the simulator printed no summary (team exit code {code}):\n{stderr[-3000:]}")
    summary = json.loads(summaries[-1]["json"])
    trace = _trace(trace_path)
    completeness = bag_completeness(bag, args.scenario, trace, stderr)
    per_process = [track.growth(args.warmup_s) for track in tracks.values()]
    agents = [p for p in per_process if p["name"].startswith("agent ") and "growth_percent" in p]
    measured = [p for p in per_process if "growth_percent" in p]
    worst = max(measured, key=lambda p: p["growth_percent"]) if measured else None
    return {
        "robots": sum(1 for name in tracks if name.startswith("agent ")),
        "team_exit_code": code,
        "ran_s": round(ended - (first_step or ended), 1),
        "rss": {
            "warmup_s": args.warmup_s,
            "sample_s": args.sample_s,
            "processes": len(per_process),
            "max_growth_percent": worst["growth_percent"] if worst else None,
            "max_growth_process": worst["name"] if worst else None,
            "agents_growth_percent_median": statistics.median(p["growth_percent"] for p in agents) if agents else None,
            "agents_rss_last_mb_median": statistics.median(p["rss_last_mb"] for p in agents) if agents else None,
            "restarts": {p["name"]: p["restarts"] for p in per_process if p["restarts"]},
            "per_process": per_process,
        },
        "simulator": {
            k: summary[k]
            for k in (
                "episodes",
                "steps",
                "agent_steps",
                "missing_actions",
                "steps_with_missing_action",
                "missing_step_fraction",
                "late_actions",
                "fallback_actions",
                "foreign_actions",
                "invalid_actions",
                "win_rate",
                "step_round_trip_ms_median",
                "step_round_trip_ms_p99",
            )
            if k in summary
        },
        "bag": completeness,
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=30.0, help="soak length, from the simulator's first step")
    parser.add_argument("--scenario", default=SCENARIO, help="the team to run")
    parser.add_argument("--export", default="", help="export directory for the scenario (default: untrained policies)")
    parser.add_argument("--warmup-s", type=float, default=60.0, help="RSS growth is measured from this time on")
    parser.add_argument("--sample-s", type=float, default=5.0, help="seconds between RSS samples")
    parser.add_argument("--settle-s", type=float, default=2.0, help="seconds into the next episode before the stop")
    parser.add_argument("--step-timeout-s", type=float, default=0.1, help="the simulator's wait for the actions")
    parser.add_argument("--seed", type=int, default=0, help="the simulator's first episode seed")
    parser.add_argument("--keep", default="", help="keep the bag, trace and logs in this directory")
    parser.add_argument("--out", default=str(RESULTS), help="where to write the figures")
    args = parser.parse_args()
    if args.minutes * 60 <= args.warmup_s:
        parser.error(f"--minutes {args.minutes} is not longer than --warmup-s {args.warmup_s}; nothing to measure")
    load_before = os.getloadavg()
    if args.keep:
        work = Path(args.keep)
        work.mkdir(parents=True, exist_ok=False)
        figures = soak(args, work)
    else:
        with tempfile.TemporaryDirectory(prefix="stsr-soak-") as tmp:
            figures = soak(args, Path(tmp))
    rss, bag = figures["rss"], figures["bag"]
    machine = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "ros_domain_id": os.environ.get("ROS_DOMAIN_ID", ""),
        "discovery_range": os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
    }
    worst = rss["max_growth_percent"]
    result = {
        "command": " ".join(["bench/bench_soak.py", *sys.argv[1:]]),
        "scenario": args.scenario,
        "robots": figures["robots"],
        "rate_hz": 10,
        "step_timeout_s": args.step_timeout_s,
        "minutes_asked": args.minutes,
        "machine": machine,
        "target": {"rss_growth_percent_below": TARGET_RSS_GROWTH_PERCENT, "recorder_loss": 0},
        "met": {
            "rss_growth": worst is not None and worst < TARGET_RSS_GROWTH_PERCENT,
            "recorder_loss": bag["recorder_loss"] == 0,
        },
        **figures,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    sim = figures["simulator"]
    print(
        f"soak {figures['ran_s']:.0f} s, {sim['episodes']} episodes, {sim['steps']} steps: RSS growth max "
        f"{rss['max_growth_percent']} % ({rss['max_growth_process']}), agents median "
        f"{rss['agents_growth_percent_median']} %; missing actions {sim['missing_actions']}/{sim['agent_steps']}; "
        f"recorder loss {bag['recorder_loss']} (observations {bag['observations_missing_from_bag']}/"
        f"{bag['observations_published']} missing)"
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
