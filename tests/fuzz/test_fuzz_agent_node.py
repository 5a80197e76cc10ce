"""The fuzz tier: seeded property-based observation messages against the agent node.

Every answer must be a mask-valid action, or a fallback flagged ``fallback=true`` (and mask-valid too whenever the
mask can be judged); the node must never raise, its counters must match what was sent, and its memory must stay
bounded. Two parts:

- in process, against ``AgentNode.handle_observation`` (the node's whole answer to one message, the function its
  subscription calls): a fresh lifecycle-activated node per example, thousands of messages in seconds; the episode and
  step rules are checked against a small reference model written here from the node's documented rules;
- over DDS, a real agent process fed a smaller fuzzed stream by a real publisher, answers checked on the wire and its
  counters read from its diagnostics topic.

The examples are derandomized (``derandomize=True``): CI sees the same messages on every run.
"""

from __future__ import annotations

import resource
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from stsr_ros._rclpy import rclpy

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from stsr_msgs.msg import AgentAction, AgentDiagnostics, AgentObservation

from stsr_ros.agent_node import AgentNode
from stsr_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS, OBSERVATION_QOS

if TYPE_CHECKING:
    from conftest import Processes

pytestmark = pytest.mark.fuzz

ROBOT = "zealot_0"
OBS_SIZE, N_ACTIONS, STOP = 62, 9, 1
IN_PROCESS_EXAMPLES = 350
DDS_MESSAGES = 400
# After a warm-up of this many messages (onnxruntime and numpy buffers allocated), a long-lived node's memory stays
# flat: measured here 0.0 MB over 18,000 more. Creating and destroying a node costs rclpy itself about 0.25 MB each, so
# memory is measured on one node that answers every message, not across the per-example nodes.
RSS_WARM_UP_MESSAGES = 2000
MAX_RSS_GROWTH_MB = 8.0
# float32 values that break arithmetic without being NaN: the largest finite, the smallest subnormal, and so on.
SPECIAL_VALUES = (float("nan"), float("inf"), -float("inf"), 3.4028235e38, -3.4028235e38, 1.4e-45, -0.0, 1e30)
FLOAT32_MAX = float(np.finfo(np.float32).max)
SCALES = (1.0, 1.0, 1e3, 1e10, 1e30, 1e38, 3.4e38)
# How the next message's (episode, step) relates to the last one sent: mostly the lock-step order, then every kind
# of disorder a network or a second publisher produces.
MOVES = (
    "next_step",
    "next_step",
    "next_step",
    "next_step",
    "repeat",
    "older_step",
    "skip",
    "next_episode",
    "older_episode",
    "step_zero_again",
    "random",
)


@dataclass(frozen=True)
class FuzzedContent:
    """What one message carries besides its ids, drawn by hypothesis and expanded with numpy from ``seed``."""

    agent_id: str
    obs_size: int
    scale: float
    specials: tuple[tuple[int, float], ...]
    mask_size: int
    mask_kind: str
    seed: int
    terminal: bool

    def observation(self) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        with np.errstate(over="ignore"):
            obs = (rng.normal(size=self.obs_size) * self.scale).astype(np.float32)
        if self.scale == SCALES[-1]:
            obs = np.clip(obs, -FLOAT32_MAX, FLOAT32_MAX)  # the largest finite values: they pass the input check
        for index, value in self.specials:
            if self.obs_size:
                obs[index % self.obs_size] = value
        return obs

    def mask(self) -> list[bool]:
        rng = np.random.default_rng(self.seed + 1)
        size = self.mask_size
        if self.mask_kind == "all":
            return [True] * size
        if self.mask_kind == "none":
            return [False] * size
        if self.mask_kind == "only_stop":
            return [i == STOP for i in range(size)]
        if self.mask_kind == "stop_forbidden":
            return [i not in {STOP, 0} for i in range(size)]
        return (rng.random(size) < 0.5).tolist()


def _content() -> st.SearchStrategy[FuzzedContent]:
    return st.builds(
        FuzzedContent,
        agent_id=st.sampled_from([ROBOT] * 8 + ["stalker_0", "", "zealot_00"]),
        obs_size=st.one_of(st.just(OBS_SIZE), st.just(OBS_SIZE), st.integers(0, 300)),
        scale=st.sampled_from(SCALES),
        specials=st.lists(st.tuples(st.integers(0, 400), st.sampled_from(SPECIAL_VALUES)), max_size=3).map(tuple),
        mask_size=st.one_of(st.just(N_ACTIONS), st.just(N_ACTIONS), st.integers(0, 40)),
        mask_kind=st.sampled_from(["all", "random", "random", "none", "only_stop", "stop_forbidden"]),
        seed=st.integers(0, 2**32 - 1),
        terminal=st.sampled_from([False] * 15 + [True]),
    )


def _messages(moves: list[tuple[str, FuzzedContent]]) -> list[AgentObservation]:
    """The fuzzed messages, with ids that follow the drawn moves from the last message sent."""
    episode, step, out = 3, 0, []
    for index, (move, content) in enumerate(moves):
        if index == 0:
            pass
        elif move == "next_step":
            step += 1
        elif move == "older_step":
            step = max(step - 2, 0)
        elif move == "skip":
            step += 3
        elif move == "next_episode":
            episode, step = min(episode + 1, 2**64 - 1), 0
        elif move == "older_episode":
            episode = max(episode - 1, 0)
        elif move == "step_zero_again":
            step = 0
        elif move == "random":
            extreme = content.seed % 5 == 0
            episode, step = (2**64 - 1, 2**32 - 1) if extreme else (content.seed % 7, (content.seed >> 3) % 2**32)
        step = min(step, 2**32 - 1)  # the message's uint32
        msg = AgentObservation()
        msg.agent_id, msg.agent_type, msg.episode_id, msg.step = content.agent_id, "zealot", episode, step
        msg.observation = content.observation()
        msg.action_mask = content.mask()
        msg.terminated = content.terminal
        out.append(msg)
    return out


class ReferenceModel:
    """The documented episode/step rules of the agent node, restated independently: which message is owed an answer
    and which counter each one bumps (no writer ever leaves in process, so a lower episode id is always stale)."""

    def __init__(self) -> None:
        self.episode: int | None = None
        self.last_step: int | None = None
        self.last_terminal = False
        self.counters: Counter[str] = Counter()
        self.far: tuple[int, int, int] | None = None
        """A candidate (episode, step, times seen in a row) awaiting confirmation: a jump of more than 1000 episodes,
        or an older episode below one nothing has continued, is adopted on its third consecutive step."""
        self.confirmed = False
        """Whether the current episode's next step has followed the observation that opened it."""

    def _candidate_run(self, episode: int, step: int) -> int:
        run = self.far[2] + 1 if self.far and self.far[0] == episode and step == self.far[1] + 1 else 1
        self.far = (episode, step, run)
        return run

    def expect(self, msg: AgentObservation) -> str:
        """'answer', 'repeat' (the previous answer again) or 'none'."""
        self.counters["observations"] += 1
        if msg.agent_id != ROBOT:
            self.counters["foreign_observations"] += 1
            return "none"
        episode, step = int(msg.episode_id), int(msg.step)
        if episode == self.episode and self.last_step is not None and step == self.last_step + 1:
            self.confirmed = True
        if self.episode is not None and episode < self.episode:
            # an older stream replaces an episode nothing has continued yet, on its third consecutive step
            if self.confirmed or self._candidate_run(episode, step) < 3:
                self.counters["stale_episode"] += 1
                return "none"
        elif self.episode is not None and episode > self.episode + 1000 and self._candidate_run(episode, step) < 3:
            self.counters["implausible_episode"] += 1
            return "none"
        if episode != self.episode:
            self.episode, self.last_step, self.far, self.confirmed = episode, None, None, False
            self.counters["episodes"] += 1
        elif self.last_step is not None and step == self.last_step:
            self.counters["repeated_steps"] += 1
            return "none" if self.last_terminal else "repeat"
        elif self.last_step is not None and step < self.last_step:
            self.counters["out_of_order_steps"] += 1
            return "none"
        elif self.last_step is not None and step > self.last_step + 1:
            self.counters["skipped_steps"] += 1
        self.last_step = step
        self.last_terminal = bool(msg.terminated or msg.truncated)
        if self.last_terminal:
            return "none"
        self._content_faults(msg)
        return "answer"

    def _content_faults(self, msg: AgentObservation) -> None:
        obs, mask = np.asarray(msg.observation, np.float32), np.asarray(msg.action_mask, bool)
        if obs.size != OBS_SIZE:
            self.counters["bad_observation_size"] += 1
        elif mask.size != N_ACTIONS:
            self.counters["bad_action_mask_size"] += 1
        elif not np.isfinite(obs).all():
            self.counters["non_finite_observation"] += 1
        elif not mask.any():
            self.counters["empty_action_mask"] += 1


def _judged(mask: np.ndarray) -> bool:
    """A mask the answer can be held to: one entry per action, something allowed."""
    return bool(mask.size == N_ACTIONS and mask.any())


def check_answer(msg: AgentObservation, answer: AgentAction, *, repeat_of: AgentAction | None = None) -> None:
    """The property every answer has: ours, echoing the ids, in range, mask-valid unless flagged, and mask-valid even
    when flagged if the mask can be judged (right length, something allowed). A repeated step gets the earlier answer
    again where this copy's mask allows it, else the flagged safe action."""
    assert (answer.agent_id, answer.episode_id, answer.step) == (ROBOT, msg.episode_id, msg.step)
    assert 0 <= answer.action < N_ACTIONS, answer
    mask = np.asarray(msg.action_mask, bool)
    judged = _judged(mask)
    if judged:
        assert mask[answer.action], f"action {answer.action} forbidden by mask {mask.astype(int).tolist()}"
    if repeat_of is not None:
        if judged and mask[repeat_of.action]:
            assert (answer.action, answer.fallback) == (repeat_of.action, repeat_of.fallback)
        else:
            assert answer.fallback
        return
    if not answer.fallback:
        assert judged, "an unflagged answer to a mask that allows nothing or has the wrong length"
        assert len(msg.observation) == OBS_SIZE
        assert np.isfinite(np.asarray(msg.observation, np.float32)).all()


def _rss_mb() -> float:
    """This process's resident memory."""
    with Path("/proc/self/statm").open() as statm:
        return int(statm.read().split()[1]) * resource.getpagesize() / 2**20


def _active_node(context: rclpy.Context, export_dir: Path) -> AgentNode:
    node = AgentNode(
        context=context,
        namespace=f"/{ROBOT}",
        parameter_overrides=[
            Parameter("policy", value=str(export_dir)),
            Parameter("agent_id", value=ROBOT),
            Parameter("log_throttle_s", value=3600.0),
        ],
    )
    node.trigger_configure()
    node.trigger_activate()
    return node


def test_fuzzed_observations_in_process(ros_context: rclpy.Context, export_dir: Path) -> None:
    """>= 10,000 fuzzed messages through the node's message handling, checked against the reference model; then all
    of them, in the order drawn, through one long-lived node whose memory must stay flat."""
    totals: Counter[str] = Counter()
    every_message: list[AgentObservation] = []

    # No shrinking: a failure is reported as drawn (a list of ~40 messages), so a failing CI run stays bounded too.
    @settings(
        max_examples=IN_PROCESS_EXAMPLES,
        derandomize=True,
        database=None,
        deadline=None,
        phases=(Phase.explicit, Phase.generate),
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(moves=st.lists(st.tuples(st.sampled_from(MOVES), _content()), min_size=20, max_size=60))
    def run(moves: list[tuple[str, FuzzedContent]]) -> None:
        node = _active_node(ros_context, export_dir)
        try:
            model = ReferenceModel()
            previous: AgentAction | None = None
            messages = _messages(moves)
            every_message.extend(messages)
            for msg in messages:
                expected = model.expect(msg)
                answer = node.handle_observation(msg)
                if expected == "none":
                    assert answer is None, (msg.episode_id, msg.step)
                    continue
                assert answer is not None, (expected, msg.episode_id, msg.step)
                if expected == "repeat":
                    assert previous is not None
                    check_answer(msg, answer, repeat_of=previous)
                else:
                    check_answer(msg, answer)
                    previous = answer
                totals["answers"] += 1
                totals["flagged"] += int(answer.fallback)
            counters = node.counters
            for name, value in model.counters.items():
                assert counters[name] == value, (name, counters[name], value)
            totals["messages"] += counters["observations"]
            totals["non_finite_output"] += counters["non_finite_output"]
            assert counters["policy_errors"] == counters["forbidden_action"] == counters["policy_unavailable"] == 0
        finally:
            node.destroy_node()

    started = time.monotonic()
    run()
    elapsed = time.monotonic() - started
    print(f"fuzz in process: {dict(totals)} in {elapsed:.1f} s")
    assert totals["messages"] >= 10_000, totals
    # The fuzzer really reached the faults it is about (else it tests nothing).
    assert totals["non_finite_output"] > 0
    assert 0 < totals["flagged"] < totals["answers"]

    node = _active_node(ros_context, export_dir)
    try:
        rss_warm = 0.0
        for index, msg in enumerate(every_message):
            answer = node.handle_observation(msg)
            if answer is not None:
                mask = np.asarray(msg.action_mask, bool)
                assert 0 <= answer.action < N_ACTIONS
                assert answer.fallback or (_judged(mask) and mask[answer.action])
                assert not _judged(mask) or mask[answer.action]
            if index == RSS_WARM_UP_MESSAGES:
                rss_warm = _rss_mb()
        growth = _rss_mb() - rss_warm
        assert node.counters["observations"] == len(every_message)
    finally:
        node.destroy_node()
    print(f"one node, {len(every_message)} messages: RSS growth {growth:.2f} MB after {RSS_WARM_UP_MESSAGES}")
    assert growth < MAX_RSS_GROWTH_MB, f"RSS grew by {growth:.1f} MB over {len(every_message)} messages"


def _process_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for pid {pid}")


@pytest.mark.ros
def test_fuzzed_observations_over_dds(processes: Processes, export_dir: Path) -> None:
    """A real agent process answers a fuzzed stream (every message owed an answer) on the wire; its diagnostics
    counters match what was sent and its memory stays flat."""
    contents = _owed_contents()
    agent = processes.start(
        "agent",
        [
            sys.executable,
            "-m",
            "stsr_ros.agent_node",
            "--ros-args",
            "-r",
            f"__ns:=/{ROBOT}",
            "-p",
            f"policy:={export_dir}",
            "-p",
            f"agent_id:={ROBOT}",
            "-p",
            "diagnostics_period_s:=0.2",
            "-p",
            "log_throttle_s:=60.0",
        ],
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.node.Node("fuzzer", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    actions: list[AgentAction] = []
    diagnostics: list[AgentDiagnostics] = []
    publisher = node.create_publisher(AgentObservation, f"/{ROBOT}/observation", OBSERVATION_QOS)
    node.create_subscription(AgentAction, f"/{ROBOT}/action", actions.append, ACTION_QOS)
    node.create_subscription(AgentDiagnostics, f"/{ROBOT}/diagnostics", diagnostics.append, DIAGNOSTICS_QOS)

    def spin_until(condition: object, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():  # type: ignore[operator]
                return
            executor.spin_once(timeout_sec=0.02)
        pytest.fail(f"timed out waiting for {what}\n{agent.output()}")

    try:
        spin_until(lambda: publisher.get_subscription_count() > 0 and diagnostics, 30.0, "the agent")
        rss_start = 0.0
        for step, content in enumerate(contents):
            msg = AgentObservation()
            msg.agent_id, msg.agent_type, msg.episode_id, msg.step = ROBOT, "zealot", 1, step
            msg.observation, msg.action_mask = content.observation(), content.mask()
            publisher.publish(msg)
            spin_until(lambda step=step: actions and actions[-1].step == step, 10.0, f"the answer to step {step}")
            check_answer(msg, actions[-1])
            if step == 50:  # after warm-up: onnxruntime and DDS buffers are allocated by then
                rss_start = _process_rss_mb(agent.popen.pid)
        growth = _process_rss_mb(agent.popen.pid) - rss_start
        flagged = sum(a.fallback for a in actions)
        expected = {"observations": len(contents), "actions_sent": len(contents), "fallbacks": flagged, "episodes": 1}

        def counters() -> dict[str, int]:
            last = diagnostics[-1]
            return dict(zip(last.counter_names, (int(v) for v in last.counter_values), strict=True))

        spin_until(lambda: all(counters()[k] == v for k, v in expected.items()), 10.0, f"counters {expected}")
        assert len(actions) == len(contents)
        assert 0 < flagged < len(contents)
        assert agent.popen.poll() is None, agent.output()
        assert growth < 16.0, f"the agent's RSS grew by {growth:.1f} MB over {len(contents)} messages"
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def _owed_contents() -> list[FuzzedContent]:
    """DDS_MESSAGES fuzzed contents for our robot that are owed an answer (not terminal), seeded.

    Collected over several examples: hypothesis starts with the simplest one, which alone would be a dull stream.
    """
    drawn: list[FuzzedContent] = []
    per_example = 50

    @settings(
        max_examples=DDS_MESSAGES // per_example,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(st.lists(_content(), min_size=per_example, max_size=per_example))
    def draw(contents: list[FuzzedContent]) -> None:
        drawn.extend(contents)

    draw()
    return [FuzzedContent(**{**vars(c), "agent_id": ROBOT, "terminal": False}) for c in drawn[:DDS_MESSAGES]]
