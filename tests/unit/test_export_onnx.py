"""The exported ONNX graphs and weights files are the torch type policies: same Q values (1e-5), same greedy actions,
same hidden state, for onnxruntime and for the robot's numpy backend.

The networks are the trainer's own classes (``AgentNetwork.type_policy``) for the tiny heterogeneous scenario
1s1z_vs_1z; the weights are a seeded initialisation, which is all an equivalence check needs, and the observation
normalisers hold statistics of inputs far from unit scale (OBS_OFFSET + OBS_SPREAD * noise), so that the parity checks
also cover the normalisation frozen into the graphs. The end-to-end test
on a trained run is ``tests/ros/test_deploy_dds_matches_offline.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import numpy.typing as npt
import onnxruntime
import pytest
import torch

from sim_node.core import SkirmishCore
from stsr_ros.contract import TeamSpec
from stsr_ros.export_manifest import INPUT_NAMES, OUTPUT_NAMES, ExportManifest, file_sha256
from stsr_ros.numpy_policy import NumpyTypePolicy
from stsr_train.config import NetworkConfig
from stsr_train.errors import PolicyInterfaceError
from stsr_train.method.networks import AgentNetwork, TypePolicy
from stsr_train.robots.export import OPSET, MaskedTypePolicy, export_type_policies

pytestmark = pytest.mark.slow  # ONNX export and onnxruntime sessions: make test-fast skips this file

SCENARIO = "1s1z_vs_1z"
OBS_OFFSET, OBS_SPREAD = 250.0, 40.0


def _raw_obs(rng: np.random.Generator, *shape: int) -> npt.NDArray[np.float32]:
    """Observations in a user's units: per-feature offsets and spreads far from the network's unit scale."""
    features = np.arange(shape[-1], dtype=np.float64) + 1.0
    return (OBS_OFFSET / features + OBS_SPREAD * features * rng.normal(size=shape)).astype(np.float32)


@pytest.fixture(scope="module")
def team() -> tuple[TeamSpec, AgentNetwork]:
    spec = SkirmishCore(SCENARIO, num_worlds=1).spec
    torch.manual_seed(7)
    network = AgentNetwork(spec, "type", True, NetworkConfig(hidden_size=32), normalize_observations=True).eval()
    rng = np.random.default_rng(11)
    for t in spec.types:
        network.obs_normalizer(t.name).update(_raw_obs(rng, 500, t.obs_size))
    return spec, network


@pytest.fixture(scope="module")
def export_dir(team: tuple[TeamSpec, AgentNetwork], tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec, network = team
    policies = {t.name: network.type_policy(t.name) for t in spec.types}
    return export_type_policies(
        policies, spec, 32, tmp_path_factory.mktemp("export"), source_run="runs/x", source_step=123, scenario=SCENARIO
    )


def test_manifest_describes_every_type(team: tuple[TeamSpec, AgentNetwork], export_dir: Path) -> None:
    spec, _ = team
    manifest = ExportManifest.read(export_dir)
    assert manifest.opset == OPSET
    assert (manifest.source_run, manifest.source_step, manifest.scenario) == ("runs/x", 123, SCENARIO)
    assert manifest.agent_names == spec.agent_names
    for agent_type in spec.types:
        entry = manifest.type_policy(agent_type.name)
        assert (entry.obs_size, entry.n_actions, entry.hidden_size) == (agent_type.obs_size, agent_type.n_actions, 32)
        assert entry.action_names == agent_type.action_names
        assert entry.safe_action == agent_type.action_names.index("stop")
        assert entry.sha256 == file_sha256(export_dir / entry.graph_file)
        assert entry.weights_file == f"{agent_type.name}.npz"
        assert entry.weights_sha256 == file_sha256(export_dir / entry.weights_file)
    # Only data formats that cannot execute code: the graphs, the weights (arrays, no pickle) and the JSON manifest.
    suffixes = sorted(p.suffix for p in export_dir.iterdir())
    assert suffixes == [".json"] + [".npz"] * len(spec.types) + [".onnx"] * len(spec.types)
    assert json.loads((export_dir / "manifest.json").read_text())["format"] == "stsr-type-policies"


def test_graph_interface_names_and_opset(export_dir: Path) -> None:
    import onnx

    for graph_file in export_dir.glob("*.onnx"):
        model = onnx.load(str(graph_file))
        assert [i.name for i in model.graph.input] == list(INPUT_NAMES)
        assert [o.name for o in model.graph.output] == list(OUTPUT_NAMES)
        assert {o.domain: o.version for o in model.opset_import}[""] == OPSET


def test_onnxruntime_matches_torch_on_random_sequences(team: tuple[TeamSpec, AgentNetwork], export_dir: Path) -> None:
    spec, network = team
    rng = np.random.default_rng(3)
    batch, steps = 5, 25
    for agent_type in spec.types:
        torch_policy = MaskedTypePolicy(network.type_policy(agent_type.name)).eval()
        session = onnxruntime.InferenceSession(str(export_dir / f"{agent_type.name}.onnx"))
        hidden = np.zeros((batch, 32), np.float32)
        last_action = np.zeros((batch, agent_type.n_actions), np.float32)
        torch_hidden = torch.zeros(batch, 32)
        torch_last = torch.zeros(batch, agent_type.n_actions)
        for _ in range(steps):
            obs = _raw_obs(rng, batch, agent_type.obs_size)
            mask = rng.random((batch, agent_type.n_actions)) < 0.5
            mask[np.arange(batch), rng.integers(0, agent_type.n_actions, batch)] = True
            q, action, hidden = session.run(
                None, {"observation": obs, "last_action": last_action, "action_mask": mask, "hidden": hidden}
            )
            with torch.no_grad():
                q_ref, action_ref, torch_hidden = torch_policy(
                    torch.from_numpy(obs), torch_last, torch.from_numpy(mask), torch_hidden
                )
            np.testing.assert_allclose(q[mask], q_ref.numpy()[mask], atol=1e-5, rtol=0)
            assert np.all(q[~mask] == -math.inf)
            np.testing.assert_array_equal(action, action_ref.numpy())
            np.testing.assert_allclose(hidden, torch_hidden.numpy(), atol=1e-5, rtol=0)
            assert mask[np.arange(batch), action].all()
            last_action = np.eye(agent_type.n_actions, dtype=np.float32)[action]
            torch_last = torch.from_numpy(last_action)


def test_type_policy_matches_the_batched_team_network(team: tuple[TeamSpec, AgentNetwork]) -> None:
    """The per-type policy that is exported computes what the trainer's team network computes for that type."""
    spec, network = team
    rng = np.random.default_rng(4)
    worlds = 3
    obs = {t.name: torch.from_numpy(_raw_obs(rng, worlds, 1, t.n_agents, t.obs_size)) for t in spec.types}
    last = {t.name: torch.zeros(worlds, 1, t.n_agents, t.n_actions) for t in spec.types}
    hidden = torch.from_numpy(rng.normal(size=(worlds, spec.n_agents, 32)).astype(np.float32))
    with torch.no_grad():
        q_team, hidden_team = network(obs, last, hidden)
        offset = 0
        for t in spec.types:
            rows = obs[t.name][:, 0].reshape(worlds * t.n_agents, -1)
            h = hidden[:, offset : offset + t.n_agents].reshape(worlds * t.n_agents, -1)
            q, h_out = network.type_policy(t.name)(rows, last[t.name][:, 0].reshape(worlds * t.n_agents, -1), h)
            np.testing.assert_allclose(q.numpy(), q_team[t.name][:, 0].reshape(worlds * t.n_agents, -1), atol=1e-5)
            np.testing.assert_allclose(
                h_out.numpy(), hidden_team[:, offset : offset + t.n_agents].reshape(worlds * t.n_agents, -1), atol=1e-5
            )
            offset += t.n_agents


def test_missing_type_policy_is_refused(team: tuple[TeamSpec, AgentNetwork], tmp_path: Path) -> None:
    spec, network = team
    only_first = {spec.types[0].name: network.type_policy(spec.types[0].name)}
    with pytest.raises(PolicyInterfaceError, match=r"no policy for types \['zealot'\]"):
        export_type_policies(only_first, spec, 32, tmp_path, source_run="r", source_step=0, scenario=SCENARIO)
    assert not (tmp_path / "manifest.json").exists()


def test_the_graph_applies_the_training_normaliser_to_raw_observations(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    """The graph starts with Sub/Div/Clip holding the training statistics (to 1e-6), and the manifest records them."""
    import onnx
    from onnx import numpy_helper

    spec, network = team
    manifest = ExportManifest.read(export_dir)
    for t in spec.types:
        model = onnx.load(str(export_dir / f"{t.name}.onnx"))
        first, second, third = model.graph.node[:3]
        assert (first.op_type, second.op_type, third.op_type) == ("Sub", "Div", "Clip")
        assert first.input[0] == "observation"
        constants = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
        normalizer = network.obs_normalizer(t.name)
        training_mean = normalizer.mean64.numpy()
        training_std = np.sqrt(normalizer.m2.numpy() / float(normalizer.count))
        np.testing.assert_allclose(constants[first.input[1]], training_mean, rtol=1e-6, atol=0)
        np.testing.assert_allclose(constants[second.input[1]], training_std, rtol=1e-6, atol=0)
        assert float(np.abs(constants[first.input[1]]).max()) > 10  # far from unit scale: normalisation matters
        recorded = manifest.extras["observation_normalization"][t.name]
        np.testing.assert_allclose(recorded["mean"], training_mean, rtol=1e-6, atol=0)
        np.testing.assert_allclose(recorded["std"], training_std, rtol=1e-6, atol=0)
        assert recorded["clip"] == normalizer.clip


def test_onnxruntime_matches_the_training_network_on_raw_observations(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    """One step of the trainer's batched team network (which normalises inside) equals the graph on raw inputs."""
    spec, network = team
    rng = np.random.default_rng(5)
    worlds = 4
    obs = {t.name: _raw_obs(rng, worlds, 1, t.n_agents, t.obs_size) for t in spec.types}
    last = {t.name: torch.zeros(worlds, 1, t.n_agents, t.n_actions) for t in spec.types}
    with torch.no_grad():
        raw = {k: torch.from_numpy(v) for k, v in obs.items()}
        q_team, hidden_team = network(raw, last, network.initial_hidden(worlds))
    offset = 0
    for t in spec.types:
        session = onnxruntime.InferenceSession(str(export_dir / f"{t.name}.onnx"))
        rows = worlds * t.n_agents
        feeds = {
            "observation": obs[t.name][:, 0].reshape(rows, -1),
            "last_action": np.zeros((rows, t.n_actions), np.float32),
            "action_mask": np.ones((rows, t.n_actions), np.bool_),
            "hidden": np.zeros((rows, 32), np.float32),
        }
        q, _, hidden = session.run(None, feeds)
        np.testing.assert_allclose(q, q_team[t.name][:, 0].reshape(rows, -1).numpy(), atol=1e-5, rtol=0)
        np.testing.assert_allclose(
            hidden, hidden_team[:, offset : offset + t.n_agents].reshape(rows, -1).numpy(), atol=1e-5, rtol=0
        )
        offset += t.n_agents


def test_weights_files_hold_float32_arrays_only_with_the_training_normaliser(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    spec, network = team
    for t in spec.types:
        with np.load(export_dir / f"{t.name}.npz", allow_pickle=False) as archive:  # refuses any pickled object
            arrays = {name: archive[name] for name in archive.files}
        assert {a.dtype for a in arrays.values()} == {np.dtype(np.float32)}
        policy = network.type_policy(t.name)
        for name, tensor in policy.state_dict().items():
            if name in arrays:
                np.testing.assert_array_equal(arrays[name], tensor.numpy())
        normalizer = network.obs_normalizer(t.name)
        np.testing.assert_array_equal(arrays["normalizer.shift"], normalizer.shift.numpy())
        np.testing.assert_array_equal(arrays["normalizer.divisor"], normalizer.divisor.numpy())
        assert float(arrays["normalizer.clip"]) == normalizer.clip


def test_numpy_policy_matches_torch_and_onnxruntime_on_random_sequences(
    team: tuple[TeamSpec, AgentNetwork], export_dir: Path
) -> None:
    """Raw observations far from unit scale, some beyond the normaliser's clip, hidden state carried for 25 steps."""
    spec, network = team
    rng = np.random.default_rng(8)
    batch, steps = 5, 25
    for agent_type in spec.types:
        torch_policy = MaskedTypePolicy(network.type_policy(agent_type.name)).eval()
        session = onnxruntime.InferenceSession(str(export_dir / f"{agent_type.name}.onnx"))
        numpy_policy = NumpyTypePolicy.load(
            export_dir / f"{agent_type.name}.npz", agent_type.obs_size, agent_type.n_actions, 32
        )
        hidden = np.zeros((batch, 32), np.float32)
        last_action = np.zeros((batch, agent_type.n_actions), np.float32)
        clipped = 0
        for _ in range(steps):
            obs = _raw_obs(rng, batch, agent_type.obs_size) * np.float32(rng.choice([1.0, 30.0]))
            mask = rng.random((batch, agent_type.n_actions)) < 0.5
            mask[np.arange(batch), rng.integers(0, agent_type.n_actions, batch)] = True
            feeds = {"observation": obs, "last_action": last_action, "action_mask": mask, "hidden": hidden}
            q, action, hidden_out = numpy_policy.step(obs, last_action, mask, hidden)
            q_onnx, action_onnx, hidden_onnx = session.run(None, feeds)
            with torch.no_grad():
                q_ref, action_ref, hidden_ref = (
                    t.numpy() for t in torch_policy(*(torch.from_numpy(feeds[name]) for name in INPUT_NAMES))
                )
            for reference_q, reference_action, reference_hidden in (
                (q_ref, action_ref, hidden_ref),
                (q_onnx, action_onnx, hidden_onnx),
            ):
                np.testing.assert_allclose(q[mask], reference_q[mask], atol=1e-5, rtol=0)
                np.testing.assert_array_equal(action, reference_action)
                np.testing.assert_allclose(hidden_out, reference_hidden, atol=1e-5, rtol=0)
            assert np.all(q[~mask] == -math.inf)
            normalizer = network.obs_normalizer(agent_type.name)
            clipped += int((np.abs((obs - normalizer.shift.numpy()) / normalizer.divisor.numpy()) > 10).sum())
            hidden, last_action = hidden_out, np.eye(agent_type.n_actions, dtype=np.float32)[action]
        assert clipped > 0  # the clip of the normaliser was exercised


class _DoubledQPolicy(TypePolicy):
    """A type policy whose forward pass does one thing more than the numpy backend knows (Q times 2)."""

    def forward(
        self, obs: torch.Tensor, last_action_onehot: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        q, hidden_out = super().forward(obs, last_action_onehot, hidden)
        return 2 * q, hidden_out


def test_a_policy_that_the_numpy_backend_does_not_compute_is_refused_at_export(
    team: tuple[TeamSpec, AgentNetwork], tmp_path: Path
) -> None:
    """The export runs the weights it wrote through the numpy backend against the torch module, so a change of the
    policy's forward pass that stsr_ros.numpy_policy does not follow cannot reach a robot (its graph alone passes)."""
    spec, network = team
    policies = {}
    for t in spec.types:
        policy = network.type_policy(t.name)
        policies[t.name] = _DoubledQPolicy(
            policy.adapter, network.trunk_of(t.name), policy.head, policy.normalizer
        ).eval()
    with pytest.raises(
        PolicyInterfaceError,
        match=r"exported weights of type 'stalker' differs from the torch policy "
        r"\(max error .*tolerance 1e-05\)",
    ):
        export_type_policies(policies, spec, 32, tmp_path, source_run="r", source_step=0, scenario=SCENARIO)
    assert (tmp_path / "stalker.onnx").is_file()  # the graph of the doubled policy exported and passed its check
    assert not (tmp_path / "manifest.json").exists()
