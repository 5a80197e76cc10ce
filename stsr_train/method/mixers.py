"""Value-decomposition mixers: QMIX (monotonic hypernetwork mixer on the global state), VDN (sum), none (IQL).

Every mixer also gives `agent_weights(state)`, the per-agent weights p_i^m of paper Eqs. 2-3 (non-negative, summing
to one over agents): how much each agent's utility moves Q_tot in this state.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import nn

from stsr_train.config import MixerKind

__all__ = ["Mixer", "QMixer", "VDNMixer", "build_mixer"]


class Mixer(nn.Module):
    """Q_tot(agent_qs (M, T, N), state (M, T, S)) -> (M, T, 1)."""

    n_agents: int

    def agent_weights(self, state: torch.Tensor) -> torch.Tensor:
        """p_i^m: (M, T, N), rows sum to 1. Uniform unless the mixer weighs agents by state."""
        return torch.full((*state.shape[:-1], self.n_agents), 1.0 / self.n_agents, device=state.device)


class QMixer(Mixer):
    """QMIX (Rashid et al. 2018): hypernetworks on the state give non-negative mixing weights (monotonic)."""

    def __init__(self, n_agents: int, state_size: int, embed_size: int, hypernet_size: int) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.embed_size = embed_size
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_size, hypernet_size), nn.ReLU(), nn.Linear(hypernet_size, n_agents * embed_size)
        )
        self.hyper_b1 = nn.Linear(state_size, embed_size)
        self.hyper_w2 = nn.Sequential(
            nn.Linear(state_size, hypernet_size), nn.ReLU(), nn.Linear(hypernet_size, embed_size)
        )
        self.hyper_v = nn.Sequential(nn.Linear(state_size, embed_size), nn.ReLU(), nn.Linear(embed_size, 1))

    def first_layer_weights(self, state: torch.Tensor) -> torch.Tensor:
        """|W1(s)|: (M, T, N, embed)."""
        weights: torch.Tensor = self.hyper_w1(state).abs()
        return weights.reshape(*state.shape[:-1], self.n_agents, self.embed_size)

    def forward(self, agent_qs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        w1 = self.first_layer_weights(state)
        b1 = self.hyper_b1(state)
        hidden = F.elu(torch.einsum("mtn,mtne->mte", agent_qs, w1) + b1)
        w2 = self.hyper_w2(state).abs()
        q_total: torch.Tensor = (hidden * w2).sum(dim=-1, keepdim=True) + self.hyper_v(state)
        return q_total

    def agent_weights(self, state: torch.Tensor) -> torch.Tensor:
        """p_i^m = sum_e |W1(s)|_ie, normalised over agents."""
        weight = self.first_layer_weights(state).sum(dim=-1)
        return weight / weight.sum(dim=-1, keepdim=True).clamp_min(1e-8)


class VDNMixer(Mixer):
    """VDN (Sunehag et al. 2018): Q_tot = sum_i Q_i."""

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents = n_agents

    def forward(self, agent_qs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return agent_qs.sum(dim=-1, keepdim=True)


def build_mixer(kind: MixerKind, n_agents: int, state_size: int, embed_size: int, hypernet_size: int) -> Mixer | None:
    """The mixer of a method; None for IQL (each agent learns its own Q_i against the team reward)."""
    if kind == "qmix":
        return QMixer(n_agents, state_size, embed_size, hypernet_size)
    if kind == "vdn":
        return VDNMixer(n_agents)
    return None
