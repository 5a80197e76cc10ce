"""QMIX and VDN mixers and the per-agent weights p_i^m of Eqs. 2-3."""

from __future__ import annotations

import torch

from stsr_train.method.mixers import QMixer, VDNMixer, build_mixer


def test_vdn_is_the_sum() -> None:
    qs = torch.randn(2, 3, 4)
    torch.testing.assert_close(VDNMixer(4)(qs, torch.zeros(2, 3, 5)), qs.sum(-1, keepdim=True))


def test_qmix_is_monotonic_in_every_agent() -> None:
    torch.manual_seed(0)
    mixer = QMixer(n_agents=3, state_size=6, embed_size=8, hypernet_size=16)
    state = torch.randn(4, 5, 6)
    qs = torch.randn(4, 5, 3, requires_grad=True)
    mixer(qs, state).sum().backward()
    assert qs.grad is not None
    assert (qs.grad >= 0).all()


def test_qmix_agent_weights_are_normalised_abs_first_layer() -> None:
    torch.manual_seed(0)
    mixer = QMixer(n_agents=3, state_size=6, embed_size=8, hypernet_size=16)
    state = torch.randn(4, 5, 6)
    weights = mixer.agent_weights(state)
    assert weights.shape == (4, 5, 3)
    torch.testing.assert_close(weights.sum(-1), torch.ones(4, 5))
    w1 = mixer.hyper_w1(state).abs().reshape(4, 5, 3, 8).sum(-1)
    torch.testing.assert_close(weights, w1 / w1.sum(-1, keepdim=True))


def test_uniform_weights_without_hypernetwork_and_no_mixer_for_iql() -> None:
    torch.testing.assert_close(VDNMixer(4).agent_weights(torch.zeros(2, 3, 5)), torch.full((2, 3, 4), 0.25))
    assert build_mixer("none", 4, 5, 8, 8) is None
