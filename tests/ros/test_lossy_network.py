"""Lossy and partitioned links: the simulator and the robots on two "hosts" (network namespaces joined by a veth
pair), real DDS discovery between them, UDP dropped at random at 0 %, 10 % and 30 %, and the link cut for 2 s.

One simulator run of five episodes; the link changes between episodes (the test watches the simulator's trace):

    episode 0: 0 %    episode 1: 10 %    episode 2: 30 %    episode 3: 0 %, cut for 2 s    episode 4: 0 %

The robots (the team launcher: one agent process per robot, and the recorder) run in the agents' namespace, so the
observations the recorder must keep cross the lossy link. Asserted: no process crashed or was restarted, no action
outside its observation's mask, every step after the cut (once the link is back) answered, and every message the
simulator published, which the recorder acknowledged, is in the bag. The figures per episode are printed (run with
``-s``) and reported in docs/DEPLOYMENT.md.

Needs root (namespaces, iptables); skipped with the reason otherwise. Only the namespaces, the veth pair and the
addresses it creates (10.213.0.1 and .2 inside its own namespaces) are touched, and removed at the end.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from sim_node.core import SkirmishCore
from stsr_ros.bags import TeamBag
from stsr_ros.bags.reader import open_reader
from stsr_ros.dds import bound_environment, write_profile

if TYPE_CHECKING:
    from conftest import Processes, RosDomain

pytestmark = pytest.mark.ros

SCENARIO = "1s1z_vs_1z"
SIM_ADDRESS, AGENTS_ADDRESS = "10.213.0.1", "10.213.0.2"
LOSS = (0.0, 0.1, 0.3, 0.0, 0.0)
"""Share of UDP packets dropped on arrival over the link, per episode (both directions)."""
CUT_EPISODE, CUT_AFTER_S, CUT_S = 3, 1.0, 2.0
"""The link is cut (every packet dropped) CUT_AFTER_S into episode CUT_EPISODE, for CUT_S."""
RECOVERED_BY_STEP = 45
"""Steps of the cut episode from here on must all be answered (at 10 Hz, over 1 s after the link is back)."""
CHAIN = "STSR_LINK"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=20)


@dataclass
class Link:
    """Two namespaces joined by a veth pair, with an iptables chain on each side's input from the link."""

    sim_ns: str
    agents_ns: str
    devices: dict[str, str] = field(default_factory=dict)

    def iptables(self, namespace: str, *args: str) -> str:
        done = subprocess.run(
            ["ip", "netns", "exec", namespace, "iptables", *args],
            check=True,
            capture_output=True,
            text=True,
            timeout=20,
        )
        return done.stdout

    def set_rules(self, *rule: str) -> int:
        """Replace the link's rule on both sides (none: a clean link); returns the packets the old rules dropped."""
        dropped = 0
        for namespace in (self.sim_ns, self.agents_ns):
            listing = self.iptables(namespace, "-L", CHAIN, "-v", "-x", "-n")
            dropped += sum(int(line.split()[0]) for line in listing.splitlines()[2:] if "DROP" in line)
            self.iptables(namespace, "-F", CHAIN)
            if rule:
                self.iptables(namespace, "-A", CHAIN, *rule, "-j", "DROP")
        return dropped

    def set_loss(self, share: float) -> int:
        if share <= 0:
            return self.set_rules()
        return self.set_rules("-p", "udp", "-m", "statistic", "--mode", "random", "--probability", f"{share}")


@pytest.fixture
def link() -> Iterator[Link]:
    if os.geteuid() != 0:
        pytest.skip("needs root: creates network namespaces, a veth pair and iptables rules")
    for tool in ("ip", "iptables"):
        if shutil.which(tool) is None:
            pytest.skip(f"needs `{tool}` (Debian packages iproute2, iptables; .ci/run installs iptables)")
    tag = os.getpid()
    devices = {"sim": f"stsrs{tag % 10**9}", "agents": f"stsra{tag % 10**9}"}  # at most 15 characters
    created = Link(f"stsr-sim-{tag}", f"stsr-agents-{tag}", devices)
    try:
        _ip("netns", "add", created.sim_ns)
    except subprocess.CalledProcessError as error:
        pytest.skip(f"`ip netns add` is not available here ({error.stderr.decode().strip()})")
    try:
        _ip("netns", "add", created.agents_ns)
        _ip(
            "link",
            "add",
            created.devices["sim"],
            "netns",
            created.sim_ns,
            "type",
            "veth",
            "peer",
            "name",
            created.devices["agents"],
            "netns",
            created.agents_ns,
        )
        for side, namespace, address in (
            ("sim", created.sim_ns, SIM_ADDRESS),
            ("agents", created.agents_ns, AGENTS_ADDRESS),
        ):
            _ip("-n", namespace, "link", "set", "lo", "up")
            _ip("-n", namespace, "addr", "add", f"{address}/24", "dev", created.devices[side])
            _ip("-n", namespace, "link", "set", created.devices[side], "up")
            created.iptables(namespace, "-N", CHAIN)
            created.iptables(namespace, "-A", "INPUT", "-i", created.devices[side], "-j", CHAIN)
        # Fast DDS leaves out an interface that is not up yet ("All whitelist interfaces were filtered out"): wait
        # for the carrier of both ends.
        for side, namespace in (("sim", created.sim_ns), ("agents", created.agents_ns)):
            deadline = time.monotonic() + 10.0
            while (
                "state UP"
                not in subprocess.run(
                    ["ip", "-n", namespace, "-o", "link", "show", created.devices[side]],
                    capture_output=True,
                    text=True,
                    timeout=20,
                    check=True,
                ).stdout
            ):
                if time.monotonic() > deadline:
                    pytest.fail(f"veth {created.devices[side]} in {namespace} did not come up within 10 s")
                time.sleep(0.05)
        yield created
    finally:
        for namespace in (created.sim_ns, created.agents_ns):  # deleting a namespace deletes its veth end and rules
            subprocess.run(["ip", "netns", "del", namespace], capture_output=True, timeout=20, check=False)


def _trace(path: Path) -> list[dict[str, object]]:
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    return (
        [json.loads(line) for line in lines[:-1]]
        if lines and not lines[-1].endswith("}")
        else [json.loads(line) for line in lines]
    )


def test_lossy_and_cut_link(
    link: Link, processes: Processes, ros_domain: RosDomain, export_dir: Path, tmp_path: Path
) -> None:
    trace_path, summary_path, bag = tmp_path / "trace.jsonl", tmp_path / "summary.json", tmp_path / "bag"
    sim_env = bound_environment(write_profile(tmp_path / "sim.xml", [SIM_ADDRESS], [AGENTS_ADDRESS]), ros_domain.env())
    agents_env = bound_environment(
        write_profile(tmp_path / "agents.xml", [AGENTS_ADDRESS], [SIM_ADDRESS]), ros_domain.env()
    )
    team = processes.start(
        "team",
        [
            "ip",
            "netns",
            "exec",
            link.agents_ns,
            sys.executable,
            "-m",
            "stsr_ros.team",
            "--export",
            str(export_dir),
            "--with-recorder",
            str(bag),
        ],
        env=agents_env,
    )
    sim = processes.start(
        "sim",
        [
            "ip",
            "netns",
            "exec",
            link.sim_ns,
            sys.executable,
            "-m",
            "sim_node.ros.sim_node",
            "--ros-args",
            "-p",
            f"scenario:={SCENARIO}",
            "-p",
            f"episodes:={len(LOSS)}",
            "-p",
            "seed:=7",
            "-p",
            "step_timeout_s:=0.2",
            "-p",
            "step_period_s:=0.1",
            "-p",
            "start_timeout_s:=90.0",
            "-p",
            "recorders:=1",
            "-p",
            f"trace_file:={trace_path}",
            "-p",
            f"summary_file:={summary_path}",
        ],
        env=sim_env,
    )

    # Episode boundaries come from the simulator's log line at the end of each episode (stderr is line-buffered;
    # its trace file is written in blocks and would tell the test an episode late).
    dropped: dict[int, int] = {}
    episode, cut_started, cut_ended = 0, None, None
    deadline = time.monotonic() + 150.0
    while sim.popen.poll() is None and time.monotonic() < deadline:
        finished = len(re.findall(r"\[sim\]: episode \d+ \(seed", sim.stderr()))
        if episode < finished < len(LOSS):
            dropped[episode] = dropped.get(episode, 0) + link.set_loss(LOSS[finished])
            episode = finished
            if episode == CUT_EPISODE:
                cut_started = time.monotonic() + CUT_AFTER_S
        if cut_started is not None and cut_ended is None and time.monotonic() >= cut_started:
            dropped[episode] = dropped.get(episode, 0) + link.set_rules("-p", "all")  # the cut: nothing passes
            time.sleep(CUT_S)
            dropped[-1] = link.set_rules()  # the link is back, clean
            cut_ended = time.monotonic()
        time.sleep(0.02)
    assert sim.wait(30.0) == 0, sim.output() + team.output()
    dropped[episode] = dropped.get(episode, 0) + link.set_loss(0.0)
    time.sleep(1.0)
    processes.stop_all(grace=15.0)  # SIGINT: the team stops its agents, the recorder closes the bag

    summary = json.loads(summary_path.read_text())
    lines = _trace(trace_path)
    steps = [line for line in lines if "actions" in line]
    dones = [line for line in lines if line.get("done")]
    assert summary["episodes"] == len(LOSS) == len(dones)

    # No crash: no agent exited (the launcher restarts one that does and says so), the recorder ran to the end.
    assert "exited with code" not in team.stderr(), team.output()
    assert "not every reader acknowledged" not in sim.stderr(), sim.output()

    # Recovery: once the link is back every step is answered again: the end of the cut episode (steps from
    # RECOVERED_BY_STEP on, over a second after the link came back even at full step rate) and the whole next one.
    assert cut_ended is not None, f"the run ended before the cut in episode {CUT_EPISODE}"
    late_in_cut_episode = [
        line for line in steps if line["episode"] == CUT_EPISODE and int(str(line["step"])) >= RECOVERED_BY_STEP
    ]
    assert all(not line["missing"] for line in late_in_cut_episode), [x for x in late_in_cut_episode if x["missing"]]
    assert sum(len(line["missing"]) for line in steps if line["episode"] == CUT_EPISODE + 1) == 0

    # The bag. What the recorder acknowledged is what it received: every message it counted is in the bag, and the
    # end of the run (which the simulator waits to see acknowledged before it exits) is there. A sample lost on the
    # link more often than the writer's KEEP_LAST history (4) allows for is never delivered, so never acknowledged:
    # the observations the recorder missed are counted per episode, and must be none on a clean link.
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    observed: dict[tuple[int, int, int], np.ndarray] = {}
    actions: dict[tuple[int, int, int], tuple[int, bool]] = {}
    episodes_in_bag, messages_in_bag = 0, 0
    for window in TeamBag(bag, spec, scenario=SCENARIO, require_episode_topic=True).windows():
        for rows in window.observations.values():
            for agent, ep, step, mask in zip(rows.agent, rows.episode_id, rows.step, rows.action_mask, strict=True):
                observed[int(agent), int(ep), int(step)] = mask
        a = window.actions
        for agent, ep, step, action, fallback in zip(a.agent, a.episode_id, a.step, a.action, a.fallback, strict=True):
            actions[int(agent), int(ep), int(step)] = (int(action), bool(fallback))
        episodes_in_bag += len(window.episodes.episode_id)
    with closing(open_reader(bag)) as reader:
        messages_in_bag = reader.message_count
    counted = re.search(r"closed bag .* after (\d+) messages", team.stderr())
    assert counted is not None, team.output()
    assert int(counted.group(1)) == messages_in_bag, "the recorder counted messages that are not in the bag"
    assert episodes_in_bag == len(LOSS)
    unrecorded: dict[int, int] = {}
    for done in dones:
        ep = int(str(done["episode"]))
        unrecorded[ep] = sum(
            (agent, ep, s) not in observed
            for agent in range(spec.n_agents)
            for s in range(int(str(done["length"])) + 1)
        )
        if LOSS[ep] == 0 and ep != CUT_EPISODE:
            assert unrecorded[ep] == 0, f"episode {ep} on a clean link: {unrecorded[ep]} observations not in the bag"
    last = dones[-1]
    assert all((agent, last["episode"], last["length"]) in observed for agent in range(spec.n_agents))
    names = list(spec.agent_names)
    for line in steps:
        for name in dict(line["actions"]):  # type: ignore[call-overload]
            if name not in line["missing"]:
                key = (names.index(name), int(str(line["episode"])), int(str(line["step"])))
                assert key in actions, f"action {key} the simulator accepted is not in the bag"
    forbidden = [k for k, (action, _) in actions.items() if k in observed and not observed[k][action]]
    # (The simulator's own invalid_actions also counts the stop it substitutes for a missing action of a dead robot.)
    assert not forbidden, f"actions outside their observation's mask: {forbidden[:5]}"

    # The figures of docs/DEPLOYMENT.md.
    print(f"\nlossy link, {SCENARIO}, 10 Hz, step timeout 0.2 s; dropped packets counted by iptables")
    print(
        "| episode | link | steps | missing actions | steps with a missing action | fallbacks | dropped packets | "
        "observations not recorded | outcome |"
    )
    for done in dones:
        ep = int(str(done["episode"]))
        ep_steps = [line for line in steps if line["episode"] == ep]
        fallbacks = sum(1 for (_, e, _), (_, fb) in actions.items() if e == ep and fb)
        where = f"{LOSS[ep]:.0%} loss" + (f", cut {CUT_S:g} s" if ep == CUT_EPISODE else "")
        drops = dropped.get(ep, 0) + (dropped.get(-1, 0) if ep == CUT_EPISODE else 0)
        print(
            f"| {ep} | {where} | {len(ep_steps)} | {sum(len(line['missing']) for line in ep_steps)} | "
            f"{sum(1 for line in ep_steps if line['missing'])} | {fallbacks} | {drops} | {unrecorded[ep]} | "
            f"{'won' if done['won'] else 'lost'} in {done['length']} |"
        )
    print(f"late actions (all episodes): {summary['late_actions']}")
