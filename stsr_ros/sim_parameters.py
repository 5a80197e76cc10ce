"""The simulator node's parameters: one definition for the node that declares them and the launchers that set them.

``sim_node.ros.sim_node`` declares :data:`SIM_PARAMETERS`; the team launcher (``stsr_ros.team``) and the launch file
(``team.launch.py``) expose the ones in :data:`LAUNCHER_PASSES` as their own flags and arguments, with these
defaults and descriptions, so no default is written twice. The robot side owns the table because the launchers are
robot-side programs that start the simulator as a process and never import it.
"""

from __future__ import annotations

from stsr_ros._params import ParameterSpec

__all__ = ["INTERFACES", "LAUNCHER_PASSES", "SIM_PARAMETERS", "sim_parameter"]

INTERFACES = ("stsr", "standard")
"""The simulator node's loops: our messages, or standard messages only (the robot-world mode)."""

SIM_PARAMETERS = (
    ParameterSpec("scenario", "MMM2", "Built-in scenario name."),
    ParameterSpec("episodes", 1, "Episodes to run before exiting."),
    ParameterSpec("seed", 0, "Episode e is reset with seed + e."),
    ParameterSpec("step_timeout_s", 1.0, "Seconds to wait for the robots' actions before substituting stop."),
    ParameterSpec("step_period_s", 0.0, "Minimum seconds per step (0.1 = 10 Hz); 0 steps as fast as answers come."),
    ParameterSpec(
        "start_timeout_s",
        60.0,
        "Seconds to wait for every robot's agent (and the recorders) to connect before episode 0; a 27-robot team "
        "on two cores takes about 20 s to start.",
    ),
    ParameterSpec(
        "recorders",
        0,
        "Recorders that must be subscribed to every robot's observation and action topic and to /episode before "
        "episode 0, so a bag holds the first step (the team launcher sets 1 with a recorder).",
    ),
    ParameterSpec("trace_file", "", "JSON-lines trace of every step."),
    ParameterSpec(
        "interface",
        "stsr",
        "Messages of the loop: stsr (AgentObservation / AgentAction per robot) or standard (every unit's odom, "
        "battery and joint_states; each robot's cmd_vel and target_pose: the simulator as a robot world, "
        "docs/DEPLOYMENT.md 'On your robots').",
    ),
    ParameterSpec(
        "markers",
        True,
        "Publish the world as visualization_msgs/MarkerArray on /world/markers each step, while the topic has a "
        "subscriber (a recorder, RViz, Foxglove).",
    ),
    ParameterSpec("summary_file", "", "Write the exit summary as JSON."),
)

LAUNCHER_PASSES = (
    "episodes",
    "seed",
    "step_timeout_s",
    "step_period_s",
    "start_timeout_s",
    "trace_file",
    "summary_file",
    "interface",
)
"""The simulator parameters a launcher takes from its user; it sets scenario and recorders itself."""


def sim_parameter(name: str) -> ParameterSpec:
    for spec in SIM_PARAMETERS:
        if spec.name == name:
            return spec
    raise KeyError(f"the simulator has no parameter {name!r}; it has {[s.name for s in SIM_PARAMETERS]!r}")
