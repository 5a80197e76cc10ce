"""Intrinsic rewards of paper Eqs. 2-4, computed by the predictor branch without gradient into the agents.

With e_i(z) = ||f_o(z, o_i, a_-i) - o'_i||^2 + lambda_e (f_r(z, o_i, a_-i) - r)^2 (the Eq. 1 error of agent i when the
forward model is given latent z) and p_i^m the mixer's per-agent weights:

    r_e = sum_i p_i^m e_i(z_{k_i})                                                   (Eq. 2, novelty)
    r_d = sum_i p_i^m (lambda_h ebar_i - e_i(z_{k_i})) / (lambda_h ebar_i + e_i(z_{k_i}) + eps),
          ebar_i = mean over the other types k != k_i of e_i(z_k)                    (Eq. 3, type distinction)
    r_tot = r + c_e(step) * clip(r_e / running_mean(r_e), 0, c_max) + c_d(step) * r_d   (Eq. 4)

r_d is in [-1, 1] per agent: positive when the agent's transition is predicted better with its own type's z than with
the other types' (docs/METHOD.md explains the sign and the normalisation). Dead agents and unplayed steps count zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from stsr_train.method.forward_model import ForwardModel, Transitions

__all__ = [
    "IntrinsicRewards",
    "NoveltyNormalizer",
    "compute_intrinsic_rewards",
    "distinction_reward",
    "exploration_reward",
    "type_error_ratio",
]

_EPS = 1e-6
# (episode, step) rows per decoder pass: keeps the (L, rows, N, decoder_size) activations in a core's L2 cache;
# on the 2-core training machine 256 rows took ~37 ms per 3s5z_vs_3s6z batch, 512 ~40, 1024 ~53, the whole batch ~60
_ROWS_PER_CHUNK = 256


def exploration_reward(own_errors: torch.Tensor, weights: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eq. 2: (M, T, N) errors with the own type's z, mixer weights, valid mask -> (M, T)."""
    return (weights * own_errors * valid).sum(dim=-1)


def distinction_reward(
    *,
    errors_by_type: torch.Tensor,
    agent_type: torch.Tensor,
    weights: torch.Tensor,
    valid: torch.Tensor,
    other_type_weight: float,
    own_errors: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 3: errors_by_type (K, M, T, N) = e_i(z_k) for every type k; agent_type (N,) -> (M, T).

    `own_errors` defaults to errors_by_type at each agent's own type (identity conditioning passes its own z's errors).
    A team with a single type has no other type to tell apart: r_d = 0.
    """
    k = errors_by_type.shape[0]
    if k < 2:
        return torch.zeros(weights.shape[:-1], device=weights.device)
    own_index = agent_type.view(1, 1, 1, -1).expand(1, *errors_by_type.shape[1:])
    at_own_type = errors_by_type.gather(0, own_index).squeeze(0)
    own = at_own_type if own_errors is None else own_errors
    others = (errors_by_type.sum(dim=0) - at_own_type) / (k - 1)
    scaled = other_type_weight * others
    per_agent = (scaled - own) / (scaled + own + _EPS)
    return (weights * per_agent * valid).sum(dim=-1)


def type_error_ratio(own_errors: torch.Tensor, other_errors: torch.Tensor, valid: torch.Tensor) -> float:
    """sum over valid agents of ebar_i (the mean error with the other types' z) / sum of e_i(z_{k_i}): 1.0 when z
    carries nothing the decoder uses; the ratio of sums, not the mean of per-agent ratios, so that an agent predicted
    almost perfectly does not dominate it. (M, T, N) inputs."""
    mask = valid.float()
    own = float((own_errors * mask).sum())
    return float((other_errors * mask).sum()) / own if own > 0 else float("nan")


class NoveltyNormalizer:
    """Divides r_e by its running mean over valid steps and clips it to [0, clip], so that it stays bounded."""

    def __init__(self, momentum: float, clip: float) -> None:
        self.momentum = momentum
        self.clip = clip
        self.mean = 0.0
        self.initialised = False

    def __call__(self, raw: torch.Tensor, filled: torch.Tensor) -> torch.Tensor:
        batch_mean = float((raw * filled).sum() / filled.sum().clamp_min(1.0))
        if not self.initialised:
            self.mean, self.initialised = batch_mean, True
        else:
            self.mean = self.momentum * self.mean + (1.0 - self.momentum) * batch_mean
        return (raw / (self.mean + _EPS)).clamp(0.0, self.clip) * filled

    def state(self) -> dict[str, float]:
        return {"mean": self.mean, "initialised": float(self.initialised)}

    def load_state(self, state: dict[str, float]) -> None:
        self.mean = float(state["mean"])
        self.initialised = bool(state["initialised"])


@dataclass
class IntrinsicRewards:
    """Per-step team intrinsic rewards (M, T): r_e raw (Eq. 2) and r_d (Eq. 3)."""

    exploration: torch.Tensor
    distinction: torch.Tensor
    type_error_ratio: float = float("nan")
    """`type_error_ratio` over the batch's valid agents (NaN unless r_d was computed: the errors it needs)."""


@torch.no_grad()
def compute_intrinsic_rewards(
    forward_model: ForwardModel,
    data: Transitions,
    weights: torch.Tensor,
    other_type_weight: float,
    need_distinction: bool,
) -> IntrinsicRewards:
    """r_e and r_d of a batch from the predictor branch, using the mean z of each type (no sampling noise).

    Every latent the rewards need (each type's z for Eq. 3, and each agent's own z) goes through the decoder in one
    pass per chunk of rows, and only the (episode, step) rows that hold a valid agent are computed: the others count
    zero in Eqs. 2-3 anyway.
    """
    valid = data.valid.float()
    n = forward_model.spec.n_agents
    by_type = forward_model.config.encoder_condition == "type"
    distinguish = need_distinction and len(forward_model.spec.types) > 1
    latents: list[torch.Tensor] = []
    if not by_type or not distinguish:  # each agent's own z, (1, N, z)
        mu, _ = forward_model.encode()
        latents.append(mu[forward_model.agent_identity].unsqueeze(0))
    if distinguish:  # every type's z given to every agent, (K, N, z)
        type_z = forward_model.type_latents()
        latents.append(type_z.unsqueeze(1).expand(-1, n, -1))
    all_latents = torch.cat(latents)  # (L, N, z)
    rows = data.valid_rows()
    played = forward_model.normalize(data).select_rows(rows)  # (R, 1, ...): one gather, then chunks are views
    errors = valid.new_zeros(all_latents.shape[0], valid.shape[0] * valid.shape[1], n)
    for start in range(0, rows.numel(), _ROWS_PER_CHUNK):
        stop = start + _ROWS_PER_CHUNK
        chunk = played.episode_slice(start, stop)
        context = forward_model.context(chunk.obs, chunk.action_onehot, normalized=True)
        chunk_errors = forward_model.prediction_errors_for_latents(chunk, all_latents, context)
        errors[:, rows[start:stop]] = chunk_errors.squeeze(2)
    errors = errors.view(-1, *valid.shape)  # (L, M, T, N)
    if not distinguish:
        r_e = exploration_reward(errors[0], weights, valid)
        return IntrinsicRewards(r_e, torch.zeros_like(r_e))
    errors_by_type = errors if by_type else errors[1:]
    own_errors = None if by_type else errors[0]  # with type conditioning an agent's own z is its type's z
    if own_errors is None:
        own_index = forward_model.agent_type.view(1, 1, 1, -1).expand(1, *errors_by_type.shape[1:])
        own_errors = errors_by_type.gather(0, own_index).squeeze(0)
    r_e = exploration_reward(own_errors, weights, valid)
    r_d = distinction_reward(
        errors_by_type=errors_by_type,
        agent_type=forward_model.agent_type,
        weights=weights,
        valid=valid,
        other_type_weight=other_type_weight,
        own_errors=own_errors,
    )
    own_index = forward_model.agent_type.view(1, 1, 1, -1).expand(1, *errors_by_type.shape[1:])
    at_own_type = errors_by_type.gather(0, own_index).squeeze(0)
    others = (errors_by_type.sum(dim=0) - at_own_type) / (errors_by_type.shape[0] - 1)
    return IntrinsicRewards(r_e, r_d, type_error_ratio(own_errors, others, valid))
