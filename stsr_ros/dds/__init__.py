"""Binding DDS to given network interfaces: a Fast DDS XML profile with an interface allowlist.

``ROS_AUTOMATIC_DISCOVERY_RANGE`` limits where discovery looks, not where sockets listen: with it set to LOCALHOST a
team's processes still held UDP sockets on 0.0.0.0 and on the machine's own address. A Fast DDS profile whose UDPv4
transport allows only the given interfaces (and replaces the built-in transports) makes every participant of the
process bind its unicast sockets to those addresses only. The profile is loaded by Fast DDS itself from the file named
by ``FASTRTPS_DEFAULT_PROFILES_FILE`` (Fast DDS 2.x, Jazzy; ``FASTDDS_DEFAULT_PROFILES_FILE`` from Fast DDS 3), with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` so that rmw_fastrtps leaves transports and discovery to the profile
(with LOCALHOST it adds a UDP transport on every interface of its own). The same file works on a stock Jazzy install.

    python -m stsr_ros.dds 127.0.0.1 -o loopback.xml                       # tests and benchmarks
    python -m stsr_ros.dds 192.168.10.7 --peer 192.168.10.1 -o robot.xml   # a robot on its radio link only
    FASTRTPS_DEFAULT_PROFILES_FILE=$PWD/robot.xml ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT \
        python -m stsr_ros.agent_node ...

See docs/DEPLOYMENT.md ("Binding DDS to given interfaces").
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from stsr_ros.errors import StsrRosError

__all__ = ["PROFILES_FILE_VARIABLES", "DdsProfileError", "bound_environment", "main", "profile_xml", "write_profile"]

PROFILES_FILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""Where Fast DDS 2.x (Jazzy's) and Fast DDS 3 look for the profiles file."""
_TRANSPORT_ID = "stsr_bound_udpv4"
_PEERS_PER_HOST = 64


class DdsProfileError(StsrRosError):
    """The addresses given for a DDS profile are not IPv4 interface addresses."""


def _checked(addresses: Sequence[str]) -> list[str]:
    if not addresses:
        raise DdsProfileError("no address given; name the interface addresses to bind to, e.g. 127.0.0.1")
    checked: list[str] = []
    for address in addresses:
        try:
            parsed = ipaddress.ip_address(address)
        except ValueError:
            raise DdsProfileError(
                f"address {address!r} is not an IP address; give the IPv4 address of each interface to bind to "
                "(`ip -4 addr` lists them)"
            ) from None
        if parsed.version != 4 or parsed.is_unspecified or parsed.is_multicast:
            raise DdsProfileError(
                f"address {address!r} cannot be bound to: give the unicast IPv4 address of an interface (0.0.0.0 is "
                "what the profile exists to avoid; IPv6 needs a UDPv6 transport, not provided here)"
            )
        checked.append(str(parsed))
    return checked


def _locators(addresses: Sequence[str], indent: str) -> str:
    return "\n".join(f"{indent}<locator><udpv4><address>{a}</address></udpv4></locator>" for a in addresses)


def profile_xml(addresses: Sequence[str], peers: Sequence[str] = ()) -> str:
    """The Fast DDS XML profile that binds every participant's UDP sockets to ``addresses`` (IPv4) only.

    Discovery is unicast to ``peers`` (the other hosts' addresses; the own addresses are always added, so processes
    of one host find each other) and never multicast: a multicast socket listens on the group on every interface.
    """
    own = _checked(addresses)
    everyone = own + [a for a in _checked(peers) if a not in own] if peers else own
    allowed = "\n".join(f'            <interface name="{a}" netmask_filter="OFF"/>' for a in own)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Written by `python -m stsr_ros.dds`: UDP only on {", ".join(own)}; unicast discovery of {", ".join(everyone)}.
     Use with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: the other ranges make rmw_fastrtps add transports and
     discovery settings of its own (LOCALHOST adds a UDP transport on every interface). -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>{_TRANSPORT_ID}</transport_id>
        <type>UDPv4</type>
        <!-- Unicast discovery probes this many participants per host; a team runs one per robot. -->
        <maxInitialPeersRange>{_PEERS_PER_HOST}</maxInitialPeersRange>
        <interfaces>
          <allowlist>
{allowed}
          </allowlist>
        </interfaces>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="stsr_bound_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- A unicast metatraffic locator and no multicast one: no socket on the multicast group. -->
          <metatrafficUnicastLocatorList>
{_locators(own, "            ")}
          </metatrafficUnicastLocatorList>
          <initialPeersList>
{_locators(everyone, "            ")}
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
{_locators(own, "          ")}
        </defaultUnicastLocatorList>
        <userTransports>
          <transport_id>{_TRANSPORT_ID}</transport_id>
        </userTransports>
        <!-- The built-in transports (UDPv4 on every interface, shared memory) are replaced, not added to. -->
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def write_profile(path: Path | str, addresses: Sequence[str], peers: Sequence[str] = ()) -> Path:
    """Write :func:`profile_xml` of ``addresses`` and ``peers`` to ``path``; returns the path."""
    path = Path(path)
    path.write_text(profile_xml(addresses, peers))
    return path


def bound_environment(profile: Path | str, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with Fast DDS told to load ``profile`` and rmw to leave
    transports and discovery to it (``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``; peers come from the profile)."""
    env = {k: v for k, v in (os.environ if base is None else base).items() if k != "ROS_STATIC_PEERS"}
    env.update(dict.fromkeys(PROFILES_FILE_VARIABLES, str(Path(profile).resolve())))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return env


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stsr_ros.dds", description=__doc__.split("\n")[0])
    parser.add_argument("addresses", nargs="+", help="IPv4 addresses of the interfaces to bind to")
    parser.add_argument("--peer", action="append", default=[], help="address of another host to discover (repeat)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="profile file to write")
    args = parser.parse_args(argv)
    try:
        path = write_profile(args.output, args.addresses, args.peer)
    except DdsProfileError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(
        f"wrote {path}; run nodes with {PROFILES_FILE_VARIABLES[0]}={path.resolve()} "
        "ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT"
    )
    return 0
