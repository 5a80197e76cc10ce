"""The agent node: one process per robot, running its type's exported policy over DDS.

Start-up contract (a lifecycle node, ``rclpy.lifecycle``):

- *configure* reads the parameters, loads the type policy (sha256-checked) and creates the ``observation``
  subscription and the ``action`` / ``diagnostics`` publishers, all relative to the node's namespace (the robot);
- *activate* starts answering observations and publishing diagnostics;
- *deactivate* stops answering; *cleanup* releases the policy and the topics.

With ``autostart`` true (the default) the node configures and activates itself at start-up, so ``ros2 run stsr_ros
agent`` alone gives a working robot; with ``autostart:=false`` a lifecycle manager (``ros2 lifecycle set``) drives it.

The node never crashes on bad input. Each fault is logged once per ``log_throttle_s`` seconds per kind, counted on the
``diagnostics`` topic, and, where the simulator is owed an action, answered with the type's safe action (stop, or
the first allowed action where the mask forbids stop) with ``fallback=true``; no answer ever carries an action that a
well-formed mask forbids. A policy that cannot be loaded (missing, failing its sha256, a manifest that is not UTF-8
JSON, a graph onnxruntime cannot load) leaves the node configured in fallback mode: it answers every observation with
stop, logs one line naming the file and the reason, and reports ``policy_unavailable`` and ``last_error``. A policy
output that is not finite (``non_finite_output``, the recurrent state is reset) or a forbidden greedy action
(``forbidden_action``) is answered the same way.

Episode order: episode ids only move forward. An observation of an older episode than the current one (a late
delivery from the previous episode) is counted as ``stale_episode`` and dropped without an answer (the simulator has
moved on and would count the answer late) and without touching the recurrent state; a late duplicate of step 0 of
the current episode is a repeated or out-of-order step like any other. The one exception: once a writer of the
observation topic has left (a simulator that exited), step 0 of a lower episode id is taken as a new simulator run
and opens an episode. A forward jump of more than ``max_episode_jump`` episodes is counted ``implausible_episode``
and dropped until 3 consecutive steps of that episode confirm it (``stsr_ros._episode_guard``), so one packet with
episode id 2^64-1 cannot make the real episodes look stale; and a first episode that nothing continued (a rogue packet
that came before the first real observation) gives way to an older stream seen on 3 consecutive steps.

Lifecycle requests that the current state does not offer (``configure`` to an active node) are answered
``success=False`` and logged, never a crash (``stsr_ros._lifecycle_guard``, the upstream rclpy fix applied here).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import QoSSubscriptionMatchedInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy_impl
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.parameter_service import ParameterService
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from rclpy.utilities import try_shutdown
from stsr_msgs.msg import AgentAction, AgentDiagnostics, AgentObservation

from stsr_ros import topics
from stsr_ros._episode_guard import DEFAULT_MAX_EPISODE_JUMP, EpisodeJumpGuard
from stsr_ros._lifecycle_guard import refuse_invalid_transitions
from stsr_ros._params import AWAITING_CONFIGURE, ParameterSpec, declare_parameters, help_text, wants_help
from stsr_ros.domain_lock import DomainBusyError, hold_domain_lock
from stsr_ros.errors import (
    InputFaultError,
    ParameterTypeError,
    PolicyExportError,
    PolicyOutputError,
    PolicyRuntimeError,
)
from stsr_ros.export_manifest import MANIFEST_FILE
from stsr_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS, OBSERVATION_QOS, STANDARD_DIAGNOSTICS_QOS
from stsr_ros.robot_io.diagnostics import DiagnosticsReport
from stsr_ros.robot_io.parameters import PROVIDER_IMPORT_FLAG, STANDARD_IO_PARAMETERS, take_provider_import

if TYPE_CHECKING:
    from stsr_ros.policy_runtime import TypePolicyRuntime
    from stsr_ros.robot_io.loop import StandardLoop

__all__ = ["PARAMETERS", "AgentNode", "main"]

RCLError = _rclpy_impl.RCLError

# Counters always present on the diagnostics topic, so a monitor sees zeros rather than missing names.
COUNTER_NAMES = (
    "observations",
    "actions_sent",
    "fallbacks",
    "episodes",
    "foreign_observations",
    "repeated_steps",
    "out_of_order_steps",
    "skipped_steps",
    "bad_observation_size",
    "bad_action_mask_size",
    "non_finite_observation",
    "empty_action_mask",
    "policy_unavailable",
    "policy_errors",
    "non_finite_output",
    "forbidden_action",
    "stale_episode",
    "implausible_episode",
)
DEFAULT_DIAGNOSTICS_PERIOD_S = 1.0


# The node's parameters: declared from here and printed by --help, one definition of each default.
PARAMETERS = (
    ParameterSpec("policy", "", "Export directory written by `python -m stsr_train export`."),
    ParameterSpec("agent_id", "", "Agent name from the TeamSpec; empty = the last part of the namespace."),
    ParameterSpec("agent_type", "", "Agent type whose policy to run; empty = the type of agent_id in the export."),
    ParameterSpec("autostart", True, "Configure and activate at start-up (false: a lifecycle manager drives it)."),
    ParameterSpec("diagnostics_period_s", DEFAULT_DIAGNOSTICS_PERIOD_S, "Seconds between diagnostics messages (> 0)."),
    ParameterSpec("log_throttle_s", 5.0, "At most one log line per fault kind in this many seconds."),
    ParameterSpec(
        "backend",
        "auto",
        "Policy evaluation: native (the weights file in one compiled C call, built on first use), numpy (the same "
        "with numpy), onnxruntime (the ONNX graph); auto: native where a C compiler builds it, else numpy.",
    ),
    ParameterSpec("intra_op_threads", 1, "onnxruntime intra-op threads, backend onnxruntime only (1 is fastest)."),
    ParameterSpec(
        "parameter_services",
        False,
        "Offer the ROS parameter services (ros2 param list/get/set); off: 6 fewer services in every wait of the loop.",
    ),
    ParameterSpec(
        "trusted_key",
        "",
        "ed25519 public key (PEM file) the export must be signed with (python -m stsr_ros.signing); empty: no check.",
    ),
    ParameterSpec(
        "oldest_signature",
        "",
        "With trusted_key: refuse an export signed before this ISO 8601 time (e.g. 2026-12-21T00:00:00Z), so an "
        "older signed export cannot be rolled back onto the robot; empty: any signing time.",
    ),
    ParameterSpec(
        "max_episode_jump",
        DEFAULT_MAX_EPISODE_JUMP,
        "A forward jump of more episodes than this is adopted only after 3 consecutive steps of it (one rogue "
        "packet with a huge episode id cannot silence the robot).",
    ),
    *STANDARD_IO_PARAMETERS,
)


def _fallback_action(action_mask: Sequence[bool], safe_action: int, n_actions: int | None = None) -> int:
    """``policy_runtime.safe_action_for``, imported on first use: the module needs numpy, which the node loads only
    after its topics exist (a sys.modules lookup from then on)."""
    from stsr_ros.policy_runtime import safe_action_for  # noqa: PLC0415 - numpy once the topics exist (see the module docstring)

    return safe_action_for(action_mask, safe_action, n_actions)


class AgentNode(LifecycleNode):
    """One robot's agent: observation in, greedy action of its type policy out."""

    def __init__(self, provider_import: str = "", **kwargs: object) -> None:
        # Without the parameter services the executor waits on 6 fewer services at every observation (bench_deploy);
        # the parameters are given at launch and read at configure, so only `ros2 param` is lost, unless asked for.
        super().__init__("agent", start_parameter_services=False, **kwargs)  # type: ignore[arg-type]
        declare_parameters(self, PARAMETERS)
        refuse_invalid_transitions(self)  # an invalid change_state request is answered, not a crash (rclpy PR 1319)
        self._episode_guard = EpisodeJumpGuard(max(int(self.get_parameter("max_episode_jump").value), 1))
        self._episode_confirmed = False
        """Whether an observation of the current episode's next step has followed the one that opened it."""
        if self.get_parameter("parameter_services").value:
            self._parameter_service = ParameterService(self)
        self.counters: Counter[str] = Counter({name: 0 for name in COUNTER_NAMES})
        self.last_error = ""
        self.policy_error = ""
        """Why the policy could not be loaded (empty when it was)."""
        self.agent_id = ""
        self.runtime: TypePolicyRuntime | None = None
        self.safe_action = 1
        self._active = False
        self._episode_id: int | None = None
        self._last_step: int | None = None
        self._writer_left = False
        self._last_answer: tuple[int, bool] | None = None
        """The answer to the last step; None when nothing was owed (the episode's final observation)."""
        self._last_logged: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()
        self._observation_subscription: Subscription | None = None
        self._action_publisher: LifecyclePublisher | None = None
        self._diagnostics_publisher: LifecyclePublisher | None = None
        self._diagnostics_timer: Timer | None = None
        # The standard-message loop (stsr_ros.robot_io): an import path only from the command line, see main().
        self._provider_import = provider_import
        self._standard: StandardLoop | None = None
        self._standard_diagnostics: LifecyclePublisher | None = None
        self._diagnostics_report: DiagnosticsReport | None = None
        self.agent_type = ""

    def resolved_agent_id(self) -> str:
        """The robot's name: the agent_id parameter, else the last part of the namespace."""
        return str(self.get_parameter("agent_id").value) or self.get_namespace().rstrip("/").split("/")[-1]

    # --- lifecycle ------------------------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            return self._configure(state)
        except Exception as error:  # rclpy's lifecycle would swallow it silently: say what failed, stay unconfigured
            self.get_logger().error(f"configure failed ({type(error).__name__}: {error}); the node stays unconfigured")
            return TransitionCallbackReturn.FAILURE

    def _configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        policy_dir = str(self.get_parameter("policy").value)
        self.agent_id = self.resolved_agent_id()
        agent_type = str(self.get_parameter("agent_type").value)
        if not self.agent_id:
            self.get_logger().error("no agent_id: set -p agent_id:=<name> or run the node in the robot's namespace")
            return TransitionCallbackReturn.FAILURE
        if self.resolve_topic_name(topics.DIAGNOSTICS) == topics.STANDARD_DIAGNOSTICS:
            self.get_logger().error(
                f"the node runs in the root namespace, where its own counters topic {topics.DIAGNOSTICS!r} would be "
                f"{topics.STANDARD_DIAGNOSTICS}, the standard diagnostic_msgs/DiagnosticArray topic every robot "
                f"publishes; run it in the robot's namespace: -r __ns:=/{self.agent_id}"
            )
            return TransitionCallbackReturn.FAILURE
        # The topics first: DDS discovery of them (in its own threads) then overlaps with loading numpy and the policy.
        self._action_publisher = self.create_lifecycle_publisher(AgentAction, topics.ACTION, ACTION_QOS)
        self._diagnostics_publisher = self.create_lifecycle_publisher(
            AgentDiagnostics, topics.DIAGNOSTICS, DIAGNOSTICS_QOS
        )
        provider = str(self.get_parameter("observation_provider").value)
        if not provider and not self._provider_import:
            self._observation_subscription = self.create_subscription(
                AgentObservation,
                topics.OBSERVATION,
                self._on_observation,
                OBSERVATION_QOS,
                event_callbacks=SubscriptionEventCallbacks(matched=self.on_observation_writers_changed),
            )
        if self.get_parameter("standard_diagnostics").value:
            self._standard_diagnostics = self.create_lifecycle_publisher(
                DiagnosticArray, topics.STANDARD_DIAGNOSTICS, STANDARD_DIAGNOSTICS_QOS
            )
            self._diagnostics_report = DiagnosticsReport(self.agent_id)
        from stsr_ros.policy_runtime import TypePolicyRuntime, open_policy_export  # noqa: PLC0415 - numpy: once the topics exist

        trusted_key = str(self.get_parameter("trusted_key").value) or None
        try:
            # One read of the manifest and one signature check; the runtime loads from this opened export.
            export = open_policy_export(
                policy_dir, trusted_key=trusted_key, oldest_signature=str(self.get_parameter("oldest_signature").value)
            )
            manifest = export.manifest
            type_policy = manifest.type_policy(agent_type) if agent_type else manifest.type_of_agent(self.agent_id)
            self.safe_action = type_policy.safe_action
            self.agent_type = type_policy.type_name
            self.runtime = TypePolicyRuntime(
                export,
                type_policy.type_name,
                backend=str(self.get_parameter("backend").value),
                intra_op_threads=int(self.get_parameter("intra_op_threads").value),
                trusted_key=trusted_key,
            )
            self.get_logger().info(
                f"agent {self.agent_id!r}: type {type_policy.type_name!r} policy from {policy_dir!r} "
                f"(run {manifest.source_run!r} step {manifest.source_step}, backend {self.runtime.backend})"
            )
            if self.runtime.backend_note:
                self.get_logger().warning(self.runtime.backend_note)
        except PolicyExportError as error:
            # The robot stays on the team in fallback mode: it answers with stop, and says why on diagnostics.
            self.runtime = None
            self.policy_error = str(error)
        except Exception as error:  # whatever a damaged file raises, the robot stays up in fallback mode
            self.runtime = None
            self.policy_error = (
                f"policy {policy_dir!r} ({MANIFEST_FILE} and its weights or graphs) cannot be loaded: "
                f"{type(error).__name__}: {error}; re-export or re-copy the directory"
            )
        if self.runtime is None:
            self._fault("policy_unavailable", f"fallback mode, every answer is stop: {self.policy_error}", count=False)
        if provider or self._provider_import:
            from stsr_ros.robot_io.loop import StandardLoop  # noqa: PLC0415 - the standard messages, imported only when used
            from stsr_ros.robot_io.provider import ProviderError  # noqa: PLC0415 - as above

            try:
                self._standard = StandardLoop(self, provider, self._provider_import, self.agent_type or agent_type)
            except ProviderError as error:
                self.get_logger().error(str(error))
                return TransitionCallbackReturn.FAILURE
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)
        self._active = True
        period = float(self.get_parameter("diagnostics_period_s").value)
        if not period > 0:
            # A zero period would make the timer fire continuously and take a whole core.
            self.get_logger().error(
                f"parameter diagnostics_period_s={period!r} must be > 0; using {DEFAULT_DIAGNOSTICS_PERIOD_S} s"
            )
            period = DEFAULT_DIAGNOSTICS_PERIOD_S
        self._diagnostics_timer = self.create_timer(period, self.publish_diagnostics)
        if self._standard is not None:
            self._standard.activate()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        if self._standard is not None:
            self._standard.deactivate()  # a zero twist while cmd_vel is still active
        if self._diagnostics_timer is not None:
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = None
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        self._release()
        return super().on_shutdown(state)

    def _release(self) -> None:
        if self._standard is not None:
            self._standard.release()
            self._standard = None
        if self._standard_diagnostics is not None:
            self.destroy_lifecycle_publisher(self._standard_diagnostics)
            self._standard_diagnostics = None
        if self._observation_subscription is not None:
            self.destroy_subscription(self._observation_subscription)
            self._observation_subscription = None
        for publisher in (self._action_publisher, self._diagnostics_publisher):
            if publisher is not None:
                self.destroy_lifecycle_publisher(publisher)
        self._action_publisher = self._diagnostics_publisher = None
        self.runtime = None

    # --- the control loop -----------------------------------------------------------------------------------------
    def _on_observation(self, msg: AgentObservation) -> None:
        answer = self.handle_observation(msg)
        if answer is not None and self._action_publisher is not None:
            self._action_publisher.publish(answer)

    def on_observation_writers_changed(self, info: QoSSubscriptionMatchedInfo) -> None:
        """A writer of the observation topic left (a simulator exited): a new run may start at a lower episode id."""
        if info.current_count_change < 0:
            self._writer_left = True

    def handle_observation(self, msg: AgentObservation) -> AgentAction | None:
        """The node's whole answer to one observation: the action to publish, or None when nothing is owed."""
        if not self._active:
            return None
        self.counters["observations"] += 1
        if msg.agent_id != self.agent_id:
            self._fault(
                "foreign_observations",
                f"observation for agent {msg.agent_id!r} arrived at agent {self.agent_id!r}; ignored "
                "(check the namespace remapping of the simulator and this node)",
            )
            return None
        episode_id, step = int(msg.episode_id), int(msg.step)
        new_run = self._writer_left and step == 0  # a simulator left and a run starts: ids may begin again
        if episode_id == self._episode_id and self._last_step is not None and step == self._last_step + 1:
            self._episode_confirmed = True  # the adopted episode goes on: not one packet's
        replaces_unconfirmed = (
            self._episode_id is not None
            and episode_id < self._episode_id
            and not self._episode_confirmed
            and self._episode_guard.confirms(episode_id, step)
        )  # the episode adopted first was one (rogue) packet's and a real stream goes on below it (_episode_guard)
        if self._episode_id is not None and episode_id < self._episode_id and not new_run and not replaces_unconfirmed:
            self._fault(
                "stale_episode",
                f"observation of episode {episode_id} (step {step}) arrived during episode {self._episode_id}; "
                "dropped: episode ids only move forward (a late delivery, or a second simulator on this domain)",
            )
            return None
        if not new_run and self._episode_guard.implausible(self._episode_id, episode_id, step):
            self._fault(
                "implausible_episode",
                f"observation of episode {episode_id} (step {step}) arrived during episode {self._episode_id}, more "
                f"than max_episode_jump={self._episode_guard.max_jump} ahead; dropped until consecutive steps of it "
                "confirm it (a rogue or corrupted packet)",
            )
            return None
        if episode_id != self._episode_id:
            self._episode_guard.reset()
            self._episode_id, self._last_step, self._writer_left = episode_id, None, False
            self._episode_confirmed = False
            self.counters["episodes"] += 1
            if self.runtime is not None:
                self.runtime.reset()
        elif self._last_step is not None and step <= self._last_step:
            if step == self._last_step:
                # Answered already: repeat the same answer without advancing the recurrent state, unless this copy's
                # mask forbids it (a conflicting duplicate): then the flagged safe action, never a forbidden one.
                self._fault("repeated_steps", f"step {step} of episode {episode_id} seen twice; re-sent the answer")
                if self._last_answer is None:
                    return None  # a copy of the episode's final observation: still nothing owed
                action, fallback = self._last_answer
                if self._mask_allows(msg.action_mask, action):
                    return self._answer(msg, action, fallback)
                return self._answer(msg, _fallback_action(msg.action_mask, self.safe_action, self._n_actions()), True)
            self._fault(
                "out_of_order_steps",
                f"step {step} of episode {episode_id} arrived after step {self._last_step}; ignored",
            )
            return None
        elif self._last_step is not None and step > self._last_step + 1:
            self._fault(
                "skipped_steps",
                f"step {step} of episode {episode_id} follows step {self._last_step}; observations were lost",
            )
        self._last_step = step
        if msg.terminated or msg.truncated:
            self._last_answer = None
            return None  # the episode's last observation: nothing is owed
        action, fallback = self._decide(msg)
        self._last_answer = (action, fallback)
        return self._answer(msg, action, fallback)

    def _n_actions(self) -> int | None:
        return self.runtime.n_actions if self.runtime is not None else None

    def _mask_allows(self, action_mask: Sequence[bool], action: int) -> bool:
        """The mask has one entry per action of this robot's type and allows ``action``."""
        n_actions = self._n_actions()
        return len(action_mask) == n_actions and 0 <= action < n_actions and bool(action_mask[action])

    def _decide(self, msg: AgentObservation) -> tuple[int, bool]:
        if self.runtime is None:
            self._fault("policy_unavailable", f"no usable policy: {self.policy_error}")
            return _fallback_action(msg.action_mask, self.safe_action), True
        try:
            return self.runtime.act(msg.observation, msg.action_mask), False
        except (InputFaultError, PolicyOutputError) as fault:
            self._fault(fault.counter, str(fault))
        except PolicyRuntimeError as error:
            self._fault("policy_errors", str(error))
        action = _fallback_action(msg.action_mask, self.safe_action, self.runtime.n_actions)
        self.runtime.record_action(action)
        return action, True

    def _answer(self, msg: AgentObservation, action: int, fallback: bool) -> AgentAction:
        answer = AgentAction()
        answer.header.stamp = self.get_clock().now().to_msg()
        answer.header.frame_id = self.agent_id
        answer.agent_id = self.agent_id
        answer.episode_id = msg.episode_id
        answer.step = msg.step
        answer.action = action
        answer.fallback = fallback
        self.counters["actions_sent"] += 1
        self.counters["fallbacks"] += int(fallback)
        return answer

    # --- faults and diagnostics -----------------------------------------------------------------------------------
    def _fault(self, counter: str, message: str, *, count: bool = True) -> None:
        if count:
            self.counters[counter] += 1
        self.last_error = f"{counter}: {message}"
        now = time.monotonic()
        throttle = float(self.get_parameter("log_throttle_s").value)
        last = self._last_logged.get(counter)
        if last is not None and now - last < throttle:
            self._suppressed[counter] += 1
            return
        self._last_logged[counter] = now
        suppressed = self._suppressed.pop(counter, 0)
        tail = f" ({suppressed} more since the last report)" if suppressed else ""
        self.get_logger().warning(f"[{counter}] {message}{tail}")

    def publish_diagnostics(self) -> None:
        if self._diagnostics_publisher is None:
            return
        msg = AgentDiagnostics()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.agent_id = self.agent_id
        msg.counter_names = list(self.counters)
        msg.counter_values = [int(v) for v in self.counters.values()]
        msg.last_error = self.last_error
        self._diagnostics_publisher.publish(msg)
        if self._standard_diagnostics is not None and self._diagnostics_report is not None:
            status = self._diagnostics_report.status(
                self.counters, policy_error=self.policy_error, last_error=self.last_error, agent_type=self.agent_type
            )
            self._standard_diagnostics.publish(self._diagnostics_report.array(msg.header.stamp, status))


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run stsr_ros agent`` and ``python -m stsr_ros.agent_node``."""
    argv = list(args) if args is not None else sys.argv
    if wants_help(argv):
        print(help_text("ros2 run stsr_ros agent", __doc__.split("\n\n")[0], PARAMETERS))
        print(
            f"\n  {PROVIDER_IMPORT_FLAG} package.module:Factory\n      An observation provider of your own, by import "
            "path (command line only, never a parameter; docs/DEPLOYMENT.md 'On your robots')."
        )
        return 0
    argv, provider_import = take_provider_import(argv)
    try:
        rclpy.init(args=argv)
        node = AgentNode(provider_import=provider_import)
    except (ParameterTypeError, RCLError) as error:  # a bad -p value or --ros-args rule: one line, no traceback
        print(f"agent: {error}", file=sys.stderr, flush=True)
        try_shutdown()
        return 2
    try:  # one robot of this name per domain on this host, before any topic exists (stsr_ros.domain_lock)
        domain_lock = hold_domain_lock(f"agent-{node.resolved_agent_id()}")
    except DomainBusyError as error:
        node.get_logger().error(str(error))
        node.destroy_node()
        try_shutdown()
        return 3
    exit_code = 0
    try:
        if node.get_parameter("autostart").value:
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                exit_code = 2  # no identity: the node could not even join the team in fallback mode
            else:
                node.trigger_activate()
        else:
            node.get_logger().info(AWAITING_CONFIGURE)  # team.launch.py configures the node on this line
        if exit_code == 0:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        exit_code = 0  # Ctrl-C or SIGINT from the team launcher: a clean stop
    finally:
        node.destroy_node()
        try_shutdown()
        domain_lock.release()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
