"""Agent networks of every layout, built from the team's types."""

from __future__ import annotations

import pytest
import torch

from stsr_train.config import NetworkConfig
from stsr_train.method.networks import AgentNetwork, build_groups
from tests.helpers.toy_env import ToyTeamEnv

SPEC = ToyTeamEnv(1).spec  # scout: 2 agents, obs 5, 4 actions; medic: 1 agent, obs 4, 3 actions
NET = NetworkConfig(embed_size=8, latent_size=8, hidden_size=6, mixer_embed_size=4, hypernet_embed_size=4)


def _inputs(rows: int = 2, steps: int = 3) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    torch.manual_seed(0)
    obs = {t.name: torch.randn(rows, steps, t.n_agents, t.obs_size) for t in SPEC.types}
    last = {t.name: torch.zeros(rows, steps, t.n_agents, t.n_actions) for t in SPEC.types}
    return obs, last


@pytest.mark.parametrize(("layout", "share"), [("type", True), ("type", False), ("shared", True), ("agent", False)])
def test_outputs_are_per_type_for_every_layout(layout: str, share: bool) -> None:
    net = AgentNetwork(SPEC, layout, share, NET)  # type: ignore[arg-type]
    obs, last = _inputs()
    q, hidden = net(obs, last, net.initial_hidden(2))
    assert q["scout"].shape == (2, 3, 2, 4)
    assert q["medic"].shape == (2, 3, 1, 3)
    assert hidden.shape == (2, 3, 6)


def test_module_structure_follows_the_layout() -> None:
    stsr = AgentNetwork(SPEC, "type", True, NET)
    assert set(stsr.adapters) == {"scout", "medic"}
    assert set(stsr.trunks) == {"shared"}
    assert stsr.adapters["scout"].obs_embed.in_features == 5  # no padding
    assert stsr.adapters["medic"].obs_embed.in_features == 4
    no_hard = AgentNetwork(SPEC, "type", False, NET)
    assert set(no_hard.trunks) == {"scout", "medic"}
    shared = AgentNetwork(SPEC, "shared", True, NET)
    (group,) = build_groups(SPEC, "shared")
    assert group.obs_size + group.agent_id_size == 5 + 3  # padded to the largest type + one-hot id of 3 agents
    assert shared.heads["all"].out_features == 4
    independent = AgentNetwork(SPEC, "agent", False, NET)
    assert set(independent.adapters) == {"scout_0", "scout_1", "medic_0"}


def test_shared_network_uses_agent_id_and_padding() -> None:
    net = AgentNetwork(SPEC, "shared", True, NET)
    obs, last = _inputs(rows=1, steps=1)
    obs["scout"][:, :, 1] = obs["scout"][:, :, 0]
    q, _ = net(obs, last, net.initial_hidden(1))
    # same observation, different agent id -> different Q
    assert not torch.allclose(q["scout"][0, 0, 0], q["scout"][0, 0, 1])


def test_hidden_state_is_carried_through_the_episode() -> None:
    net = AgentNetwork(SPEC, "type", True, NET)
    obs, last = _inputs(rows=1, steps=4)
    whole, _ = net(obs, last, net.initial_hidden(1))
    hidden = net.initial_hidden(1)
    for t in range(4):
        q, hidden = net(
            {k: v[:, t : t + 1] for k, v in obs.items()}, {k: v[:, t : t + 1] for k, v in last.items()}, hidden
        )
        torch.testing.assert_close(q["scout"][:, 0], whole["scout"][:, t])


def test_type_policy_matches_the_team_network() -> None:
    net = AgentNetwork(SPEC, "type", True, NET)
    obs, last = _inputs(rows=1, steps=2)
    whole, _ = net(obs, last, net.initial_hidden(1))
    policy = net.type_policy("medic")
    hidden = torch.zeros(1, 6)
    for t in range(2):
        q, hidden = policy(obs["medic"][:, t, 0], last["medic"][:, t, 0], hidden)
        torch.testing.assert_close(q, whole["medic"][:, t, 0])
    assert policy.adapter is net.adapters["medic"]  # shares parameters, no copy
    with pytest.raises(ValueError, match="layout='shared' has no per-type policy"):
        AgentNetwork(SPEC, "shared", True, NET).type_policy("medic")


@pytest.mark.parametrize(("layout", "share"), [("type", True), ("shared", True), ("agent", False)])
def test_embedding_equals_the_adapter_on_zero_padded_inputs_with_agent_ids(layout: str, share: bool) -> None:
    """The shared layout's per-type embedding is the adapter on [padded obs, one-hot id] and the padded action."""
    net = AgentNetwork(SPEC, layout, share, NET)  # type: ignore[arg-type]
    obs, _ = _inputs()
    last = {
        t.name: torch.nn.functional.one_hot(torch.randint(0, t.n_actions, (2, 3, t.n_agents)), t.n_actions).float()
        for t in SPEC.types
    }
    with torch.no_grad():
        fast = net.embed(obs, last)
        for group, embedding in zip(net.groups, fast, strict=True):
            reference = net.adapters[group.name](*net._group_inputs(group, obs, last))
            torch.testing.assert_close(embedding, reference, rtol=1e-6, atol=1e-6)
