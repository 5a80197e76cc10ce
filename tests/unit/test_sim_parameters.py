"""The simulator's parameters are defined once: the node declares the table the launchers read (issue 14)."""

from __future__ import annotations

from sim_node.ros import sim_node
from stsr_ros import team
from stsr_ros.sim_parameters import LAUNCHER_PASSES, SIM_PARAMETERS, sim_parameter


def test_the_node_declares_the_table_and_the_team_launcher_takes_its_defaults() -> None:
    assert sim_node.PARAMETERS is SIM_PARAMETERS
    defaults = vars(team.build_parser().parse_args(["--export", "x"]))
    for name in LAUNCHER_PASSES:
        assert defaults[name] == sim_parameter(name).default, name
    assert sim_parameter("start_timeout_s").default == 60.0
