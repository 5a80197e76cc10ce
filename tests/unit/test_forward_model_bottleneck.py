"""The type bottleneck of issue 27: with decoder_inputs='bottleneck' the decoder learns the type only through z.

Synthetic transitions where the two types' observations are drawn alike and only their dynamics differ (type a's
feature 0 moves +1, type b's -1): the only way to predict the next observation is to know the type. The leaky model
(per-type adapter and head, the model before issue 27) learns it without z; the bottleneck model has to use z.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention

from stsr_ros.contract import AgentTypeSpec, TeamSpec
from stsr_train.config import ForwardModelConfig, NetworkConfig, TrainConfig
from stsr_train.errors import ConfigError
from stsr_train.method.forward_model import ForwardModel, Transitions, reverse_gradient
from stsr_train.method.intrinsic import compute_intrinsic_rewards
from stsr_train.method.type_probe import TypeProbe

_NETWORK = NetworkConfig(embed_size=16, latent_size=16, hidden_size=16)


def _spec(b_obs_size: int) -> TeamSpec:
    sizes = (("a", 2, 6, 4), ("b", 2, b_obs_size, 3))
    return TeamSpec(
        tuple(
            AgentTypeSpec(n, tuple(f"{n}_{i}" for i in range(c)), o, k, tuple(f"x{j}" for j in range(k)))
            for n, c, o, k in sizes
        ),
        state_size=4,
        episode_limit=8,
    )


def _transitions(spec: TeamSpec, rows: int, generator: torch.Generator, *, reveal: bool = False) -> Transitions:
    obs, actions, next_obs = {}, {}, {}
    for k, t in enumerate(spec.types):
        o = torch.randn(rows, 1, t.n_agents, t.obs_size, generator=generator)
        if reveal:  # a feature that names the type, as a unit-kind one-hot would
            o[..., -1] = 1.0 if k == 0 else -1.0
        a = torch.randint(0, t.n_actions, (rows, 1, t.n_agents), generator=generator)
        nxt = o.clone()
        nxt[..., 0] += 1.0 if k == 0 else -1.0  # the type's own dynamics
        nxt[..., 1] += 0.5 * o[..., 2]  # and a shared one
        obs[t.name], actions[t.name], next_obs[t.name] = o, F.one_hot(a, t.n_actions).float(), nxt
    valid = torch.ones(rows, 1, spec.n_agents, dtype=torch.bool)
    return Transitions(obs, actions, next_obs, torch.zeros(rows, 1), valid)


def _train(
    decoder_inputs: str, spec: TeamSpec, *, steps: int, reveal: bool = False
) -> tuple[ForwardModel, float, float]:
    """Eq. 1 steps with a probe trained on the side; the model, the probe's mean accuracy over the last quarter of
    the steps (one batch's is noisy while the adversary and the adapter play their game) and its chance level."""
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    model = ForwardModel(spec, _NETWORK, ForwardModelConfig(decoder_inputs=decoder_inputs, decoder_size=32))  # type: ignore[arg-type]
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    probe = TypeProbe(model.context_size, len(spec.types))
    probe_optimizer = torch.optim.Adam(probe.parameters(), lr=3e-2)
    accuracies, chance = [], math.nan
    for step in range(steps):
        data = _transitions(spec, 32, generator, reveal=reveal)
        loss = model.loss(data)
        optimizer.zero_grad()
        loss.total.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        assert loss.context is not None
        labels = model.agent_type.expand(data.valid.shape)[data.valid]
        result = probe.fit_step(loss.context[data.valid], labels, probe_optimizer)
        if step >= steps - steps // 4:
            accuracies.append(result.accuracy)
        chance = result.chance
    return model, sum(accuracies) / len(accuracies), chance


def _error_ratio(model: ForwardModel, spec: TeamSpec) -> float:
    data = _transitions(spec, 128, torch.Generator().manual_seed(1))
    weights = torch.full(data.valid.shape, 1.0 / spec.n_agents)
    return compute_intrinsic_rewards(model, data, weights, 1.0, True).type_error_ratio


def test_the_probe_finds_the_type_in_the_leaky_decoders_inputs() -> None:
    """The probe can fail: on the leaky model's per-type adapters it reads the type almost always."""
    _, accuracy, chance = _train("leaky", _spec(4), steps=60)
    assert chance == 0.5
    assert accuracy > 0.9


def test_with_the_bottleneck_swapping_z_between_types_ruins_the_prediction() -> None:
    spec = _spec(6)
    model, _, _ = _train("bottleneck", spec, steps=100)
    assert _error_ratio(model, spec) > 1.5  # the error with the other type's z is much larger: z carries the type
    data = _transitions(spec, 16, torch.Generator().manual_seed(2))
    context = model.context(data.obs, data.action_onehot)
    own = model.type_latents()[model.agent_type].expand(16, 1, -1, -1)
    swapped = model.type_latents()[1 - model.agent_type].expand(16, 1, -1, -1)
    with torch.no_grad():
        predicted_own, _ = model.predict(data.obs, context, own)
        predicted_swapped, _ = model.predict(data.obs, context, swapped)
    moved = (predicted_swapped["a"][..., 0] - predicted_own["a"][..., 0]).mean()
    assert moved < -1.0  # a's feature 0 predicted to move as b's does (-1) instead of +1: a shift of about -2


def test_the_leaky_decoder_predicts_as_well_with_the_other_types_z() -> None:
    """The issue's finding on our runs (r_d ~0): the leaky model learns the type without z."""
    spec = _spec(6)
    model, _, _ = _train("leaky", spec, steps=150)
    assert _error_ratio(model, spec) < 1.2


def test_the_adversary_hides_a_feature_that_names_the_type() -> None:
    """Observations of different sizes (padding) and a type-naming feature: the probe ends near chance."""
    _, accuracy, chance = _train("bottleneck", _spec(4), steps=200, reveal=True)
    assert abs(accuracy - chance) < 0.15  # (the leaky model: 1.0 on the same data)


def test_the_agents_adapter_is_the_shared_adapter_on_the_types_padded_input() -> None:
    torch.manual_seed(0)
    spec = _spec(4)
    model = ForwardModel(spec, _NETWORK, ForwardModelConfig())
    data = _transitions(spec, 8, torch.Generator().manual_seed(3))
    state = model.type_adapter_state("b")
    padded_obs = F.pad(data.obs["b"], (0, 2))
    padded_action = F.pad(data.action_onehot["b"], (0, 1))
    shared = model.adapter(padded_obs, padded_action)
    own = F.relu(
        F.linear(data.obs["b"], state["obs_embed.weight"], state["obs_embed.bias"])
        + F.linear(data.action_onehot["b"], state["action_embed.weight"])
    )
    torch.testing.assert_close(own, shared)
    torch.testing.assert_close(
        model.representation(data.obs, data.action_onehot)[..., 2:, :], F.relu(model.shared_layer(shared))
    )


def test_gradient_reversal_flips_the_gradient_only() -> None:
    x = torch.ones(3, requires_grad=True)
    y = reverse_gradient(x, 0.5)
    assert torch.equal(y, x)
    y.sum().backward()  # type: ignore[no-untyped-call]
    assert x.grad is not None
    assert torch.equal(x.grad, torch.full((3,), -0.5))


def test_an_unknown_decoder_inputs_value_is_refused_with_the_choices() -> None:
    config = TrainConfig()
    config.forward_model.decoder_inputs = "typed"  # type: ignore[assignment]
    with pytest.raises(
        ConfigError, match=r"forward_model.decoder_inputs='typed' is not allowed; choose one of bottleneck, leaky"
    ):
        config.validate()
