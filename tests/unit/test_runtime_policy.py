"""The robot-side runtime: same greedy actions as the torch policy, input faults that leave its state intact,
integrity and manifest errors that say what to do, and no torch anywhere on the robot."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_node.core import SkirmishCore
from stsr_ros.contract import TeamSpec
from stsr_ros.errors import (
    BadActionMaskError,
    BadObservationError,
    EmptyActionMaskError,
    ForbiddenActionError,
    NonFiniteObservationError,
    NonFiniteOutputError,
    PolicyExportError,
    PolicyIntegrityError,
)
from stsr_ros.export_manifest import file_sha256
from stsr_ros.policy_runtime import TypePolicyRuntime, safe_action_for
from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork
from stsr_train.robots.export import MaskedTypePolicy, export_type_policies

SCENARIO = "1s1z_vs_1z"
HIDDEN = 16


@pytest.fixture(scope="module")
def team() -> tuple[TeamSpec, AgentNetwork]:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    torch.manual_seed(11)
    return spec, AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=HIDDEN)).eval()


@pytest.fixture(scope="module")
def export_dir(team: tuple[TeamSpec, AgentNetwork], tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec, network = team
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    return export_type_policies(
        policies, spec, HIDDEN, tmp_path_factory.mktemp("export"), source_run="r", source_step=1, scenario=SCENARIO
    )


def _torch_greedy(policy: MaskedTypePolicy, observations: np.ndarray, masks: np.ndarray) -> list[int]:
    """The trainer's semantics: zero hidden state and zero last action at the start, one-hot of the action after."""
    n_actions = masks.shape[1]
    hidden, last, actions = torch.zeros(1, HIDDEN), torch.zeros(1, n_actions), []
    with torch.no_grad():
        for obs, mask in zip(observations, masks, strict=True):
            _, action, hidden = policy(torch.from_numpy(obs[None]), last, torch.from_numpy(mask[None]), hidden)
            actions.append(int(action[0]))
            last = torch.nn.functional.one_hot(action, n_actions).float()
    return actions


def _episode(rng: np.random.Generator, obs_size: int, n_actions: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    observations = rng.normal(size=(steps, obs_size)).astype(np.float32)
    masks = rng.random((steps, n_actions)) < 0.6
    masks[:, 1] = True
    return observations, masks


def test_runtime_reproduces_torch_greedy_actions_across_episodes(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    spec, network = team
    rng = np.random.default_rng(0)
    for agent_type in spec.types:
        runtime = TypePolicyRuntime(export_dir, agent_type.name)
        policy = MaskedTypePolicy(network.type_policy(agent_type.name)).eval()
        for _ in range(2):  # the second episode checks that reset() really restarts the recurrent state
            observations, masks = _episode(rng, agent_type.obs_size, agent_type.n_actions, 30)
            runtime.reset()
            got = [runtime.act(o, m) for o, m in zip(observations, masks, strict=True)]
            assert got == _torch_greedy(policy, observations, masks)
            assert len(set(got)) > 1  # a policy that always answers the same would make this test vacuous


def test_input_faults_name_the_problem_and_leave_the_state_untouched(export_dir: Path) -> None:
    runtime = TypePolicyRuntime(export_dir, "stalker")
    good_obs, good_mask = np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool)
    reference = TypePolicyRuntime(export_dir, "stalker")
    with pytest.raises(BadObservationError, match=r"observation of length 3 for type 'stalker', which observes 91"):
        runtime.act(np.zeros(3), good_mask)
    with pytest.raises(BadActionMaskError, match=r"action mask of length 2 for type 'stalker', which has 11 actions"):
        runtime.act(good_obs, [True, True])
    bad = good_obs.copy()
    bad[[4, 9]] = [np.nan, np.inf]
    with pytest.raises(NonFiniteObservationError, match=r"non-finite values at indices \[4, 9\] \(e\.g\. nan\)"):
        runtime.act(bad, good_mask)
    with pytest.raises(EmptyActionMaskError, match=r"allows none of its 11 actions"):
        runtime.act(good_obs, np.zeros(runtime.n_actions, bool))
    rng = np.random.default_rng(5)
    observations, masks = _episode(rng, runtime.obs_size, runtime.n_actions, 10)
    assert [runtime.act(o, m) for o, m in zip(observations, masks, strict=True)] == [
        reference.act(o, m) for o, m in zip(observations, masks, strict=True)
    ]


def test_changed_graph_fails_its_sha256(export_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    graph = copy / "zealot.onnx"
    graph.write_bytes(graph.read_bytes()[:-1] + b"\x00")
    with pytest.raises(PolicyIntegrityError, match=r"zealot\.onnx' has sha256 '[0-9a-f]{64}' but the manifest records"):
        TypePolicyRuntime(copy, "zealot")
    TypePolicyRuntime(copy, "stalker")  # the other type's graph is intact and still loads


def test_manifest_errors_say_what_to_do(export_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(PolicyExportError, match=r"no manifest\.json in .*python -m stsr_train export"):
        TypePolicyRuntime(tmp_path, "stalker")
    with pytest.raises(
        PolicyExportError, match=r"agent type 'marine' is not in this export; it holds \('stalker', 'zealot'\)"
    ):
        TypePolicyRuntime(export_dir, "marine")
    copy = tmp_path / "old"
    shutil.copytree(export_dir, copy)
    raw = json.loads((copy / "manifest.json").read_text())
    raw["format_version"] = 99
    (copy / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(PolicyExportError, match=r"format_version 99; this runtime reads version 1"):
        TypePolicyRuntime(copy, "stalker")


def test_a_finite_but_huge_observation_raises_a_non_finite_output_and_resets_the_state(export_dir: Path) -> None:
    """3.4e38 everywhere passes the input check; Q and the GRU state became NaN and the graph's argmax picked a
    forbidden action (0) that the old runtime returned, with the NaN state carried into every later step."""
    runtime = TypePolicyRuntime(export_dir, "zealot")
    reference = TypePolicyRuntime(export_dir, "zealot")
    rng = np.random.default_rng(3)
    observations, masks = _episode(rng, runtime.obs_size, runtime.n_actions, 8)
    masks[:, 0] = False
    runtime.act(observations[0], masks[0])
    with pytest.raises(NonFiniteOutputError, match=r"policy output is not finite .* max \|value\| 3\.39.*e\+38; the "
                       r"recurrent state was reset"):  # fmt: skip
        runtime.act(np.full(runtime.obs_size, 3.4e38, np.float32), masks[1])
    runtime.record_action(safe_action_for(masks[1], runtime.safe_action))
    reference.record_action(safe_action_for(masks[1], runtime.safe_action))
    got = [runtime.act(o, m) for o, m in zip(observations[2:], masks[2:], strict=True)]
    assert got == [reference.act(o, m) for o, m in zip(observations[2:], masks[2:], strict=True)]
    assert all(masks[2 + i, a] for i, a in enumerate(got))


def _with_constant_action(export_dir: Path, tmp_path: Path, type_name: str, action: int) -> Path:
    """A copy of the export whose graph for ``type_name`` always answers ``action``, whatever the mask (a damaged or
    wrongly built graph), with the manifest's sha256 updated so it loads."""
    import onnx
    from onnx import TensorProto, helper

    copy = tmp_path / "constant_action"
    shutil.copytree(export_dir, copy)
    graph_path = copy / f"{type_name}.onnx"
    model = onnx.load(str(graph_path))
    for node in model.graph.node:
        node.output[:] = ["unused_action" if name == "action" else name for name in node.output]
    constant = helper.make_tensor("forced", TensorProto.INT64, [1], [action])
    model.graph.node.append(helper.make_node("Constant", [], ["action"], value=constant))
    onnx.save(model, str(graph_path))
    manifest = json.loads((copy / "manifest.json").read_text())
    for entry in manifest["types"]:
        if entry["type_name"] == type_name:
            entry["sha256"] = file_sha256(graph_path)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    return copy


def test_a_greedy_action_that_the_mask_forbids_is_never_returned(export_dir: Path, tmp_path: Path) -> None:
    runtime = TypePolicyRuntime(_with_constant_action(export_dir, tmp_path, "zealot", 0), "zealot")
    mask = np.ones(runtime.n_actions, bool)
    assert runtime.act(np.zeros(runtime.obs_size, np.float32), mask) == 0
    mask[0] = False
    with pytest.raises(ForbiddenActionError, match=r"the graph chose action 0, which the mask \[0, 1, 1, .*forbids"):
        runtime.act(np.zeros(runtime.obs_size, np.float32), mask)


def test_safe_action_is_stop_where_the_mask_allows_it_else_the_first_allowed_action() -> None:
    assert safe_action_for([True, True, False], 1) == 1
    assert safe_action_for([False, False, True], 1) == 2
    assert safe_action_for([False, False, False], 1) == 1  # nothing allowed: stop, flagged by the caller
    assert safe_action_for([False, True], 1, n_actions=3) == 1  # a mask of the wrong length cannot be judged


def test_a_graph_that_onnxruntime_cannot_load_is_an_export_error(export_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "export"
    shutil.copytree(export_dir, copy)
    (copy / "zealot.onnx").write_bytes(b"not an onnx graph")
    manifest = json.loads((copy / "manifest.json").read_text())
    for entry in manifest["types"]:
        if entry["type_name"] == "zealot":
            entry["sha256"] = hashlib.sha256(b"not an onnx graph").hexdigest()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(PolicyExportError, match=r"zealot\.onnx' of type 'zealot' matches its sha256 but onnxruntime "
                       r"cannot load it \(.*\); the export is damaged"):  # fmt: skip
        TypePolicyRuntime(copy, "zealot")


# Torch is made unimportable before anything else runs, so any import of it on the robot path fails loudly.
_NO_TORCH = """
import sys
sys.modules["torch"] = None
import numpy as np
import stsr_ros.agent_node, stsr_ros.team
from stsr_ros.policy_runtime import TypePolicyRuntime
runtime = TypePolicyRuntime(sys.argv[1], "zealot")
action = runtime.act(np.zeros(runtime.obs_size, np.float32), np.ones(runtime.n_actions, bool))
assert sys.modules["torch"] is None and not [m for m in sys.modules if m.startswith("torch.")]
print("action", action)
"""


def test_robot_side_runs_where_torch_cannot_be_imported(export_dir: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-c", _NO_TORCH, str(export_dir)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("action ")
    # The check is real: the same wrapper makes a torch import fail.
    probe = subprocess.run(
        [sys.executable, "-c", 'import sys; sys.modules["torch"] = None; import torch'],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert probe.returncode != 0
    assert "ModuleNotFoundError" in probe.stderr or "ImportError" in probe.stderr
