"""Small tensor helpers over per-type episode tensors, shared by the learner, forward model and rollout."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention

from stsr_ros.contract import TeamSpec

__all__ = ["active_agents", "concat_agents", "last_action_onehot", "onehot_actions"]


def onehot_actions(spec: TeamSpec, actions: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """int actions (..., n_t) -> float one-hot (..., n_t, A_t)."""
    return {t.name: F.one_hot(actions[t.name], t.n_actions).float() for t in spec.types}


def last_action_onehot(spec: TeamSpec, actions: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Episode actions (M, T, n_t) -> the one-hot *previous* action at each of T+1 steps (zeros at step 0)."""
    out = {}
    for name, onehot in onehot_actions(spec, actions).items():
        out[name] = torch.cat([torch.zeros_like(onehot[:, :1]), onehot], dim=1)
    return out


def concat_agents(spec: TeamSpec, per_type: dict[str, torch.Tensor], agent_dim: int = 2) -> torch.Tensor:
    """Per-type tensors with an agent axis -> one tensor in team agent order."""
    parts = [per_type[t.name] for t in spec.types]
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=agent_dim)


def active_agents(spec: TeamSpec, avail: dict[str, torch.Tensor]) -> torch.Tensor:
    """(M, T, N) bool: an agent acts unless only action 0 (no_op, SMAC's dead-agent convention) is available."""
    parts = []
    for t in spec.types:
        a = avail[t.name]
        parts.append(a[..., 1:].any(dim=-1) if t.n_actions > 1 else a[..., 0])
    return torch.cat(parts, dim=-1) if len(parts) > 1 else parts[0]
