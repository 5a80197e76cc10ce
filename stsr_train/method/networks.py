"""Recurrent agent networks for every method, built from data (the team's types) and two switches.

An agent network is: input adapter (obs + one-hot last action -> shared embedding) -> shared layer -> GRU trunk ->
Q head. Which agents share which module is decided by the layout:

- ``type``   (STSR): one adapter and one Q head per type, no padding; the trunk (shared layer + GRU) is shared by all
  types when ``share_trunk`` (hard parameter sharing) or one per type otherwise (ablation no-hard-sharing);
- ``shared`` (QMIX/VDN/IQL baselines): one network for all agents; observations zero-padded to the largest type plus a
  one-hot agent id, actions beyond an agent's own count are cut off (equivalent to masking them);
- ``agent``  (independent): one network per agent.

Inputs and outputs are always per type: ``obs[type]`` (M, T, n_t, obs_t), Q ``[type]`` (M, T, n_t, A_t), and the
hidden state is (M, N, H) in team agent order.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import nn

from stsr_ros.contract import TeamSpec
from stsr_train.config import Layout, NetworkConfig
from stsr_train.method.normalizers import InputNormalizer

__all__ = [
    "AgentNetwork",
    "PolicyGroup",
    "Segment",
    "Trunk",
    "TypeAdapter",
    "TypePolicy",
    "build_groups",
]


@dataclass(frozen=True)
class Segment:
    """Agents start..stop of one type, a contiguous run of a group's members."""

    type_name: str
    start: int
    stop: int


@dataclass(frozen=True)
class PolicyGroup:
    """Agents that share one adapter and one Q head (full parameter sharing inside the group)."""

    name: str
    segments: tuple[Segment, ...]
    team_offset: int
    n_agents: int
    obs_size: int
    n_actions: int
    agent_id_size: int


def build_groups(spec: TeamSpec, layout: Layout) -> list[PolicyGroup]:
    """The groups of a layout, in team agent order (their concatenation is the team)."""
    if layout == "type":
        groups, offset = [], 0
        for t in spec.types:
            groups.append(
                PolicyGroup(t.name, (Segment(t.name, 0, t.n_agents),), offset, t.n_agents, t.obs_size, t.n_actions, 0)
            )
            offset += t.n_agents
        return groups
    if layout == "agent":
        groups, offset = [], 0
        for t in spec.types:
            for k, agent in enumerate(t.agent_names):
                groups.append(PolicyGroup(agent, (Segment(t.name, k, k + 1),), offset, 1, t.obs_size, t.n_actions, 0))
                offset += 1
        return groups
    segments = tuple(Segment(t.name, 0, t.n_agents) for t in spec.types)
    return [
        PolicyGroup(
            "all",
            segments,
            0,
            spec.n_agents,
            max(t.obs_size for t in spec.types),
            max(t.n_actions for t in spec.types),
            spec.n_agents,
        )
    ]


class TypeAdapter(nn.Module):
    """Maps one type's observation and one-hot action into the shared embedding space (no padding)."""

    def __init__(self, obs_size: int, n_actions: int, embed_size: int) -> None:
        super().__init__()
        self.obs_embed = nn.Linear(obs_size, embed_size)
        self.action_embed = nn.Linear(n_actions, embed_size, bias=False)

    def forward(self, obs: torch.Tensor, action_onehot: torch.Tensor) -> torch.Tensor:
        return F.relu(self.obs_embed(obs) + self.action_embed(action_onehot))


class Trunk(nn.Module):
    """Shared representation layer followed by the GRU; hard-shared across types in STSR."""

    def __init__(self, embed_size: int, latent_size: int, hidden_size: int) -> None:
        super().__init__()
        self.shared_layer = nn.Linear(embed_size, latent_size)
        self.gru = nn.GRU(latent_size, hidden_size, batch_first=True)

    def represent(self, embedding: torch.Tensor) -> torch.Tensor:
        return F.relu(self.shared_layer(embedding))

    def forward(self, embedding: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """embedding (M, T, E), hidden (M, H) -> outputs (M, T, H), last hidden (M, H)."""
        out, last = self.gru(self.represent(embedding), hidden.unsqueeze(0).contiguous())
        return out, last.squeeze(0)


class AgentNetwork(nn.Module):
    """The agent networks of a whole team; one batched call per step serves every world and agent."""

    def __init__(
        self,
        spec: TeamSpec,
        layout: Layout,
        share_trunk: bool,
        config: NetworkConfig,
        *,
        normalize_observations: bool = False,
        clip: float = 10.0,
    ) -> None:
        super().__init__()
        self.spec = spec
        self.layout = layout
        self.hidden_size = config.hidden_size
        self.groups = build_groups(spec, layout)
        self.share_trunk = share_trunk or len(self.groups) == 1
        self.adapters = nn.ModuleDict(
            {g.name: TypeAdapter(g.obs_size + g.agent_id_size, g.n_actions, config.embed_size) for g in self.groups}
        )
        trunk_names = ["shared"] if self.share_trunk else [g.name for g in self.groups]
        self.trunks = nn.ModuleDict(
            {n: Trunk(config.embed_size, config.latent_size, config.hidden_size) for n in trunk_names}
        )
        self.heads = nn.ModuleDict({g.name: nn.Linear(config.hidden_size, g.n_actions) for g in self.groups})
        # per type, before any padding: what a robot of that type applies to its own observation
        self.obs_normalizers = nn.ModuleDict(
            {t.name: InputNormalizer(t.obs_size, enabled=normalize_observations, clip=clip) for t in spec.types}
        )
        self._type_slot = {}
        offset = 0
        for t in spec.types:
            self._type_slot[t.name] = offset
            offset += t.n_agents

    def obs_normalizer(self, type_name: str) -> InputNormalizer:
        return self.obs_normalizers[type_name]  # type: ignore[return-value]

    def trunk_of(self, group_name: str) -> Trunk:
        return self.trunks["shared" if self.share_trunk else group_name]  # type: ignore[return-value]

    def initial_hidden(self, rows: int) -> torch.Tensor:
        return torch.zeros(rows, self.spec.n_agents, self.hidden_size, device=next(self.parameters()).device)

    def _group_inputs(
        self, group: PolicyGroup, obs: dict[str, torch.Tensor], last_action: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        obs_parts, action_parts = [], []
        for seg in group.segments:
            o = obs[seg.type_name][:, :, seg.start : seg.stop]
            a = last_action[seg.type_name][:, :, seg.start : seg.stop]
            if o.shape[-1] < group.obs_size:
                o = F.pad(o, (0, group.obs_size - o.shape[-1]))
            if a.shape[-1] < group.n_actions:
                a = F.pad(a, (0, group.n_actions - a.shape[-1]))
            obs_parts.append(o)
            action_parts.append(a)
        o = obs_parts[0] if len(obs_parts) == 1 else torch.cat(obs_parts, dim=2)
        a = action_parts[0] if len(action_parts) == 1 else torch.cat(action_parts, dim=2)
        if group.agent_id_size:
            ids = torch.eye(group.agent_id_size, dtype=o.dtype, device=o.device)
            ids = ids[group.team_offset : group.team_offset + group.n_agents]
            o = torch.cat([o, ids.expand(o.shape[0], o.shape[1], -1, -1)], dim=-1)
        return o, a

    def normalize(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Each type's observations through its normaliser: what the adapters read."""
        return {name: self.obs_normalizers[name](o) for name, o in obs.items()}

    def embed(
        self, obs: dict[str, torch.Tensor], last_action: dict[str, torch.Tensor], *, normalized: bool = False
    ) -> list[torch.Tensor]:
        """Adapter outputs per group, each (M, T, n_g, E), from the raw observations (normalised here) or, with
        `normalized`, from observations that already went through `normalize`."""
        if not normalized:
            obs = self.normalize(obs)
        return [self._embed_group(g, obs, last_action) for g in self.groups]

    def _embed_group(
        self, group: PolicyGroup, obs: dict[str, torch.Tensor], last_action: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """The group's adapter on [obs zero-padded to the group's size, one-hot agent id] and its padded action.

        A group of several types (layout 'shared') is computed per type on the adapter's weight columns that the
        type's features meet, plus the id column of each agent as a per-agent bias: the same function as the
        adapter on padded inputs, without building them (QMIX on 3s5z_vs_3s6z batches: the embedding's no-grad
        forward 16 -> 8 ms, its backward unchanged, the whole update about 4 % faster; bench/bench_train.py).
        """
        adapter = typing.cast(TypeAdapter, self.adapters[group.name])
        if len(group.segments) == 1 and not group.agent_id_size:
            seg = group.segments[0]
            embedding: torch.Tensor = adapter(
                obs[seg.type_name][:, :, seg.start : seg.stop], last_action[seg.type_name][:, :, seg.start : seg.stop]
            )
            return embedding
        obs_weight, action_weight = adapter.obs_embed.weight, adapter.action_embed.weight
        parts = []
        for seg in group.segments:
            agent_type = self.spec[seg.type_name]
            o = obs[seg.type_name][:, :, seg.start : seg.stop]
            a = last_action[seg.type_name][:, :, seg.start : seg.stop]
            parts.append(
                F.linear(o, obs_weight[:, : agent_type.obs_size])
                + F.linear(a, action_weight[:, : agent_type.n_actions])
            )
        x = parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)
        bias: torch.Tensor = adapter.obs_embed.bias
        if group.agent_id_size:
            first = group.obs_size + group.team_offset
            bias = bias + obs_weight[:, first : first + group.n_agents].t()  # (n_g, E): agent k's id column
        return F.relu(x + bias)

    def representation(self, obs: dict[str, torch.Tensor], last_action: dict[str, torch.Tensor]) -> torch.Tensor:
        """The shared-layer output of every agent, (M, T, N, latent): the RL branch of the representation."""
        parts = [
            self.trunk_of(g.name).represent(e) for g, e in zip(self.groups, self.embed(obs, last_action), strict=True)
        ]
        return torch.cat(parts, dim=2)

    def forward(
        self,
        obs: dict[str, torch.Tensor],
        last_action: dict[str, torch.Tensor],
        hidden: torch.Tensor,
        *,
        normalized: bool = False,
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """obs, last_action per type (M, T, n_t, *), hidden (M, N, H) -> Q per type (M, T, n_t, A_t), hidden.

        `normalized`: obs already went through `normalize` (the learner normalises a batch once for both networks).
        """
        embeddings = self.embed(obs, last_action, normalized=normalized)
        rows, steps = embeddings[0].shape[0], embeddings[0].shape[1]
        outputs: list[torch.Tensor] = []
        last_hidden: list[torch.Tensor] = []
        if self.share_trunk:
            x = torch.cat(embeddings, dim=2) if len(embeddings) > 1 else embeddings[0]
            n = x.shape[2]
            flat = x.permute(0, 2, 1, 3).reshape(rows * n, steps, -1)
            out, last = self.trunks["shared"](flat, hidden.reshape(rows * n, -1))
            out = out.reshape(rows, n, steps, -1).permute(0, 2, 1, 3)
            offset = 0
            for g in self.groups:
                outputs.append(out[:, :, offset : offset + g.n_agents])
                offset += g.n_agents
            new_hidden = last.reshape(rows, n, -1)
        else:
            for g, e in zip(self.groups, embeddings, strict=True):
                flat = e.permute(0, 2, 1, 3).reshape(rows * g.n_agents, steps, -1)
                h0 = hidden[:, g.team_offset : g.team_offset + g.n_agents].reshape(rows * g.n_agents, -1)
                out, last = self.trunks[g.name](flat, h0)
                outputs.append(out.reshape(rows, g.n_agents, steps, -1).permute(0, 2, 1, 3))
                last_hidden.append(last.reshape(rows, g.n_agents, -1))
            new_hidden = torch.cat(last_hidden, dim=1)
        q_parts: dict[str, list[torch.Tensor]] = {t.name: [] for t in self.spec.types}
        for g, out in zip(self.groups, outputs, strict=True):
            q = self.heads[g.name](out)
            offset = 0
            for seg in g.segments:
                count = seg.stop - seg.start
                q_parts[seg.type_name].append(q[:, :, offset : offset + count, : self.spec[seg.type_name].n_actions])
                offset += count
        q_values = {k: (v[0] if len(v) == 1 else torch.cat(v, dim=2)) for k, v in q_parts.items()}
        return q_values, new_hidden

    def type_policy(self, type_name: str) -> TypePolicy:
        """The policy of one type (layout 'type' only), sharing this network's parameters."""
        if self.layout != "type":
            raise ValueError(f"layout={self.layout!r} has no per-type policy; only layout 'type' (STSR) has one")
        return TypePolicy(
            self.adapters[type_name],  # type: ignore[arg-type]
            self.trunk_of(type_name),
            self.heads[type_name],  # type: ignore[arg-type]
            self.obs_normalizers[type_name],  # type: ignore[arg-type]
        )


class TypePolicy(nn.Module):
    """One type's policy for one step: (obs[B, obs_t], last_action_onehot[B, A_t], hidden[B, H]) -> (q, hidden).

    The GRU runs as a GRUCell whose parameters are the trunk's GRU parameters (same gate layout), which keeps the
    module plain matmuls for export. The observation normaliser comes first, so the exported graph starts with its
    frozen statistics (Sub, Div, Clip) and the robot feeds raw observations.
    """

    def __init__(self, adapter: TypeAdapter, trunk: Trunk, head: nn.Linear, normalizer: InputNormalizer) -> None:
        super().__init__()
        self.normalizer = normalizer
        self.adapter = adapter
        self.shared_layer = trunk.shared_layer
        self.cell = nn.GRUCell(trunk.gru.input_size, trunk.gru.hidden_size)
        # share, not copy: the policy is a view of the trained network
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            setattr(self.cell, name, getattr(trunk.gru, f"{name}_l0"))
        self.head = head
        self.hidden_size = trunk.gru.hidden_size

    def forward(
        self, obs: torch.Tensor, last_action_onehot: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        latent = F.relu(self.shared_layer(self.adapter(self.normalizer(obs), last_action_onehot)))
        hidden_out = self.cell(latent, hidden)
        return self.head(hidden_out), hidden_out
