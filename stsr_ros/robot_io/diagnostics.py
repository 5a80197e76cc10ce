"""The agent's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray), for the standard tooling.

One ``DiagnosticStatus`` per robot, named ``stsr_agent: <robot>`` with ``hardware_id`` = the robot, at the node's
``diagnostics_period_s``. Its level:

- ERROR when no policy is loaded (fallback mode: every answer is stop); the message is the reason;
- WARN when, since the previous status, the node answered with a fallback, saw observations lost, repeated or out
  of order, dropped a stale episode, or stopped the base because observations stopped arriving; the message names
  the counters that moved;
- OK otherwise.

Its key-values are every counter of the node (the same as the ``diagnostics`` topic of stsr_msgs), the agent type and
the last error. diagnostic_aggregator and rqt_robot_monitor read it as they read any driver's.
"""

from __future__ import annotations

from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

__all__ = ["WARN_COUNTERS", "DiagnosticsReport"]

WARN_COUNTERS = (
    "fallbacks",
    "skipped_steps",
    "repeated_steps",
    "out_of_order_steps",
    "stale_episode",
    "observation_timeouts",
)
"""Counters whose increase since the last status makes it WARN (falling back, or late / lost observations)."""


class DiagnosticsReport:
    """Builds one robot's DiagnosticArray from its counters; remembers the last counters to see what moved."""

    def __init__(self, agent_id: str) -> None:
        self.agent_id = agent_id
        self._previous: dict[str, int] = {}

    def status(
        self, counters: Mapping[str, int], *, policy_error: str, last_error: str, agent_type: str
    ) -> DiagnosticStatus:
        status = DiagnosticStatus()
        status.name = f"stsr_agent: {self.agent_id}"
        status.hardware_id = self.agent_id
        moved = {
            name: counters.get(name, 0) - self._previous.get(name, 0)
            for name in WARN_COUNTERS
            if counters.get(name, 0) > self._previous.get(name, 0)
        }
        self._previous = dict(counters)
        if policy_error:
            status.level = DiagnosticStatus.ERROR
            status.message = f"no policy loaded, answering stop: {policy_error}"
        elif moved:
            status.level = DiagnosticStatus.WARN
            status.message = "since the last report: " + ", ".join(f"{name} +{delta}" for name, delta in moved.items())
        else:
            status.level = DiagnosticStatus.OK
            status.message = "answering with its type policy"
        values = [KeyValue(key=name, value=str(int(value))) for name, value in counters.items()]
        values.append(KeyValue(key="agent_type", value=agent_type))
        values.append(KeyValue(key="last_error", value=last_error))
        status.values = values
        return status

    def array(self, stamp: object, status: DiagnosticStatus) -> DiagnosticArray:
        message = DiagnosticArray()
        message.header.stamp = stamp
        message.status = [status]
        return message
