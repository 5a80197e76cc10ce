"""The parts of the standard-message loop that need no DDS: /diagnostics levels, where a provider comes from, and the
command-line flag that is the only way to name one by import path."""

from __future__ import annotations

from stsr_ros._rclpy import rclpy  # noqa: F401 (the guard that sets up the ROS message packages)

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from stsr_ros.robot_io.diagnostics import DiagnosticsReport
from stsr_ros.robot_io.parameters import PROVIDER_IMPORT_FLAG, take_provider_import
from stsr_ros.robot_io.provider import ProviderError, SkirmishOdometryProvider, load_provider_factory


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_diagnostics_levels_follow_the_counters() -> None:
    report = DiagnosticsReport("stalker_0")
    counters = {"observations": 10, "fallbacks": 0, "skipped_steps": 0}
    ok = report.status(counters, policy_error="", last_error="", agent_type="stalker")
    assert (ok.level, ok.name, ok.hardware_id) == (DiagnosticStatus.OK, "stsr_agent: stalker_0", "stalker_0")
    assert _values(ok) == {
        "observations": "10",
        "fallbacks": "0",
        "skipped_steps": "0",
        "agent_type": "stalker",
        "last_error": "",
    }
    warn = report.status(
        {**counters, "fallbacks": 2, "skipped_steps": 1}, policy_error="", last_error="x", agent_type="stalker"
    )
    assert warn.level == DiagnosticStatus.WARN
    assert warn.message == "since the last report: fallbacks +2, skipped_steps +1"
    again = report.status(
        {**counters, "fallbacks": 2, "skipped_steps": 1}, policy_error="", last_error="x", agent_type="stalker"
    )
    assert again.level == DiagnosticStatus.OK, "a counter that did not move since the last report is no warning"
    error = report.status(counters, policy_error="policy '/p' is missing", last_error="", agent_type="")
    assert error.level == DiagnosticStatus.ERROR
    assert error.message == "no policy loaded, answering stop: policy '/p' is missing"


def test_a_provider_import_path_comes_only_from_the_command_line_flag() -> None:
    argv = ["agent", PROVIDER_IMPORT_FLAG, "mypkg.obs:Provider", "--ros-args", "-p", "policy:=x"]
    assert take_provider_import(argv) == (["agent", "--ros-args", "-p", "policy:=x"], "mypkg.obs:Provider")
    assert take_provider_import(["agent", f"{PROVIDER_IMPORT_FLAG}=a.b:C"]) == (["agent"], "a.b:C")
    inside = ["agent", "--ros-args", PROVIDER_IMPORT_FLAG, "a.b:C"]
    assert take_provider_import(inside) == (inside, ""), "inside --ros-args it is not ours to take"


def test_providers_are_found_by_name_or_import_path_and_refused_with_the_fix() -> None:
    assert load_provider_factory("skirmish") is SkirmishOdometryProvider
    assert load_provider_factory("ignored", "stsr_ros.robot_io.provider:SkirmishOdometryProvider") is (
        SkirmishOdometryProvider
    )
    with pytest.raises(ProviderError, match=r"observation_provider 'nope' is neither built in .*'skirmish'"):
        load_provider_factory("nope")
    with pytest.raises(ProviderError, match=r"'no_colon' is not of the form package.module:Factory"):
        load_provider_factory("", "no_colon")
    with pytest.raises(ProviderError, match=r"'no_such_module_x:F' cannot be loaded .*install the package"):
        load_provider_factory("", "no_such_module_x:F")
