"""Two teams started at the same instant on one domain cannot both run (issue 30, N5: the DDS check raced).

- The lock itself (``stsr_ros.domain_lock``): two processes released at the same instant, 20 times: exactly one
  gets it each time, and the other's error names the domain (and the holder's pid once it has written it).
- Whole teams: two ``python -m stsr_ros.team --with-sim`` started at once on one domain, ``TEAM_ROUNDS`` times
  (``$STSR_TWO_TEAMS_ROUNDS``, 2 in CI on two cores; run with 20 once, reported in the merge notes): one team runs
  its episode with no missing or foreign action, the other stops before starting a child.
- A second agent of the same robot name, or a second simulator, started by hand on the same host is refused.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from conftest import Processes, RosDomain

pytestmark = pytest.mark.ros

LOCK_ROUNDS = 20
TEAM_ROUNDS = int(os.environ.get("STSR_TWO_TEAMS_ROUNDS", "2"))
SCENARIO = "1s1z_vs_1z"

# Says it is polling, waits for the start file, then takes the lock at once and holds it until the release file
# exists (the test writes it once the other taker has exited: the loser always tries while the lock is held).
LOCK_TAKER = """
import os, sys, time
from pathlib import Path
from stsr_ros.domain_lock import DomainBusyError, hold_domain_lock
go, release = Path(sys.argv[1]), Path(sys.argv[2])
print("READY", flush=True)
while not go.exists():
    time.sleep(0.001)
try:
    held = hold_domain_lock("team")
except DomainBusyError as error:
    print("BUSY", error, flush=True)
    sys.exit(3)
print("HELD", flush=True)
deadline = time.monotonic() + 60.0
while not release.exists() and time.monotonic() < deadline:
    time.sleep(0.01)
"""


@pytest.fixture
def lock_env(ros_domain: RosDomain, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """This test's own lock directory (the host's default one is shared with whatever else runs here)."""
    monkeypatch.setenv("STSR_LOCK_DIR", str(tmp_path / "locks"))
    return {**ros_domain.env(), "STSR_LOCK_DIR": str(tmp_path / "locks")}


def test_of_two_processes_released_at_once_exactly_one_holds_the_lock(
    processes: Processes, lock_env: dict[str, str], tmp_path: Path
) -> None:
    for round_ in range(LOCK_ROUNDS):
        go, release = tmp_path / f"go-{round_}", tmp_path / f"release-{round_}"
        argv = [sys.executable, "-c", LOCK_TAKER, str(go), str(release)]
        takers = [processes.start(f"taker-{round_}-{i}", argv, env=lock_env) for i in range(2)]
        for taker in takers:
            taker.wait_for_output("READY", 60.0)  # both interpreters up and polling
        go.touch()
        deadline = time.monotonic() + 60.0
        while all(taker.popen.poll() is None for taker in takers) and time.monotonic() < deadline:
            time.sleep(0.01)
        release.touch()  # one has exited (the loser, or a winner that failed): the other may go
        codes = sorted(taker.wait(60.0) for taker in takers)
        assert codes == [0, 3], [t.output() for t in takers]
        busy = next(t for t in takers if t.popen.returncode == 3).stdout()
        assert re.search(r"ROS_DOMAIN_ID=\d+: 'team' is already held on this host", busy), busy


def _team(processes: Processes, name: str, export_dir: Path, env: dict[str, str], summary: Path) -> object:
    argv = [
        sys.executable,
        "-m",
        "stsr_ros.team",
        "--export",
        str(export_dir),
        "--with-sim",
        "--episodes",
        "1",
        "--step-timeout-s",
        "5.0",
        "--summary-file",
        str(summary),
        "--agent-param",
        "backend:=numpy",
    ]
    return processes.start(name, argv, env=env)


def test_two_teams_started_at_once_never_both_run(
    processes: Processes, lock_env: dict[str, str], export_dir: Path, tmp_path: Path
) -> None:
    """Failed on the code of 2026-12-20 in 2 of 8 trials (both teams ran and cross-talked)."""
    for round_ in range(TEAM_ROUNDS):
        summaries = [tmp_path / f"summary-{round_}-{i}.json" for i in range(2)]
        teams = [_team(processes, f"team-{round_}-{i}", export_dir, lock_env, summaries[i]) for i in range(2)]
        codes = [team.wait(240.0) for team in teams]  # type: ignore[attr-defined]
        outputs = [team.output() for team in teams]  # type: ignore[attr-defined]
        assert sorted(codes) == [0, 2], outputs
        loser = codes.index(2)
        assert "'team' is already held on this host" in outputs[loser], outputs[loser]
        assert "[team] started" not in outputs[loser]  # it started no child
        report = json.loads(summaries[1 - loser].read_text())
        assert (report["episodes"], report["missing_actions"], report["foreign_actions"]) == (1, 0, 0), report
        assert not summaries[loser].exists()
        print(
            f"round {round_}: team {1 - loser} ran ({report['missing_actions']} missing, 0 foreign), "
            f"team {loser} refused"
        )


def test_a_second_agent_of_the_same_name_and_a_second_simulator_are_refused(
    processes: Processes, lock_env: dict[str, str], export_dir: Path
) -> None:
    agent = [
        sys.executable,
        "-m",
        "stsr_ros.agent_node",
        "--ros-args",
        "-r",
        "__ns:=/zealot_0",
        "-p",
        f"policy:={export_dir}",
        "-p",
        "backend:=numpy",
    ]
    first = processes.start("first-agent", agent, env=lock_env)
    deadline = time.monotonic() + 60.0
    while "policy from" not in first.stderr():  # the node's log: stderr
        assert time.monotonic() < deadline, first.output()
        assert first.popen.poll() is None, first.output()
        time.sleep(0.1)
    second = processes.start("second-agent", agent, env=lock_env)
    assert second.wait(60.0) == 3, second.output()
    assert "'agent-zealot_0' is already held on this host" in second.output()
    assert first.popen.poll() is None
    sim = [sys.executable, "-m", "sim_node.ros.sim_node", "--ros-args", "-p", f"scenario:={SCENARIO}"]
    first_sim = processes.start("first-sim", [*sim, "-p", "start_timeout_s:=60.0"], env=lock_env)
    lock = Path(lock_env["STSR_LOCK_DIR"]) / f"domain-{lock_env['ROS_DOMAIN_ID']}-sim.lock"
    deadline = time.monotonic() + 60.0
    while not (lock.exists() and lock.read_text().strip() == str(first_sim.popen.pid)):
        assert time.monotonic() < deadline, first_sim.output()
        time.sleep(0.1)
    second_sim = processes.start("second-sim", sim, env=lock_env)
    assert second_sim.wait(60.0) == 2, second_sim.output()
    assert "sim: ROS_DOMAIN_ID=" in second_sim.stderr()
    assert "'sim' is already held on this host" in second_sim.stderr()
    assert first_sim.popen.poll() is None
