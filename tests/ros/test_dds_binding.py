"""DDS binding: with the profile of ``stsr_ros.dds`` a robot's UDP sockets are on the given address only (checked with
``ss``), and bound processes still talk to each other; without it they listen on every interface."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from stsr_ros.dds import DdsProfileError, bound_environment, profile_xml, write_profile

if TYPE_CHECKING:
    from conftest import Processes, RosDomain, StartedProcess

pytestmark = pytest.mark.ros

# Publishes observations to /probe_0 until an action comes back, then prints it and stays up (sockets for ss).
PROBE = """
import sys, time
import rclpy
from stsr_msgs.msg import AgentAction, AgentObservation
from stsr_ros.qos import ACTION_QOS, OBSERVATION_QOS
rclpy.init()
node = rclpy.create_node("probe")
got = []
node.create_subscription(AgentAction, "/probe_0/action", got.append, ACTION_QOS)
publisher = node.create_publisher(AgentObservation, "/probe_0/observation", OBSERVATION_QOS)
deadline, step = time.monotonic() + 40.0, 0
while not got and time.monotonic() < deadline:
    publisher.publish(AgentObservation(agent_id="probe_0", agent_type="stalker", episode_id=0, step=step,
                                       observation=[0.0] * 4, action_mask=[True, True]))
    step += 1
    rclpy.spin_once(node, timeout_sec=0.2)
print(f"action {got[0].action} fallback {got[0].fallback}" if got else "no action", flush=True)
end = time.monotonic() + 30.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.2)
"""


def _udp_addresses(pid: int) -> set[str]:
    """Local addresses of the UDP sockets of process ``pid``, from ``ss -uanp``."""
    listing = subprocess.run(["ss", "-uanp"], capture_output=True, text=True, check=True, timeout=10).stdout
    addresses = set()
    for line in listing.splitlines():
        if f"pid={pid}," in line:
            local = line.split()[3]
            addresses.add(local.rsplit(":", 1)[0])
    return addresses


def _start_pair(processes: Processes, env: dict[str, str], tag: str) -> tuple[StartedProcess, StartedProcess]:
    # An agent with no policy runs in fallback mode: it answers every observation with its safe action.
    agent = processes.start(
        f"agent_{tag}",
        [
            sys.executable,
            "-m",
            "stsr_ros.agent_node",
            "--ros-args",
            "-r",
            "__ns:=/probe_0",
            "-p",
            "policy:=/nonexistent",
        ],
        env=env,
    )
    probe = processes.start(f"probe_{tag}", [sys.executable, "-c", PROBE], env=env)
    probe.wait_for_output("action", 60.0)
    assert "action 1 fallback True" in probe.stdout(), probe.output() + agent.output()
    time.sleep(1.0)  # discovery of both sides done: every socket the participants open is open
    return agent, probe


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs `ss` (Debian package iproute2) to list sockets")
def test_loopback_profile_binds_every_socket_to_127_0_0_1(
    processes: Processes, ros_domain: RosDomain, tmp_path: Path
) -> None:
    profile = write_profile(tmp_path / "loopback.xml", ["127.0.0.1"])
    agent, probe = _start_pair(processes, bound_environment(profile, ros_domain.env()), "bound")
    for process in (agent, probe):
        addresses = _udp_addresses(process.popen.pid)
        assert addresses, f"{process.name} holds no UDP socket: the check would prove nothing"
        assert addresses == {"127.0.0.1"}, f"{process.name} has UDP sockets on {sorted(addresses)}"
    processes.stop_all()

    # The control: the test environment alone (LOCALHOST discovery) still listens on 0.0.0.0.
    agent, _ = _start_pair(processes, ros_domain.env(), "unbound")
    assert _udp_addresses(agent.popen.pid) - {"127.0.0.1"}, "without the profile the sockets were already bound"


def test_profile_names_each_address_and_refuses_bad_ones() -> None:
    xml = profile_xml(["10.213.0.1"], peers=["10.213.0.2"])
    assert '<interface name="10.213.0.1" netmask_filter="OFF"/>' in xml
    assert re.search(r"<initialPeersList>\s*<locator><udpv4><address>10.213.0.1</address>.*10.213.0.2", xml, re.S)
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in xml
    assert "metatrafficMulticastLocatorList" not in xml
    with pytest.raises(DdsProfileError, match=r"address '0.0.0.0' cannot be bound to"):
        profile_xml(["0.0.0.0"])
    with pytest.raises(DdsProfileError, match=r"address 'eth0' is not an IP address"):
        profile_xml(["eth0"])
    with pytest.raises(DdsProfileError, match=r"no address given"):
        profile_xml([])
