"""Running statistics that make the learner independent of the env's reward scale and of its sensors' units.

- `RewardScaler`: the extrinsic reward divided by the running standard deviation of the discounted return
  G_t = r_t + gamma G_{t-1} (started at zero at each episode's first step), as PPO's reward-scaling wrappers do.
  It also tracks the running mean of |r| per played step, the unit in which the intrinsic coefficients are a share.
- `InputNormalizer`: (x - mean) / std per feature, clipped to +-clip, over the valid rows seen so far; one per agent
  type for observations (it lives in the agent network, so the exported graph carries it) and one for the mixer's
  global state.

Statistics are accumulated in float64 with Chan's parallel update and only change when the trainer feeds a rollout
(`update`), never inside a learner update, so a resumed run restores them bit for bit from its checkpoint.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

__all__ = ["InputNormalizer", "RewardScaler", "discounted_returns"]

# below this spread a feature (or the return) counts as constant: it is centred but not divided (std taken as 1)
_MIN_STD = 1e-8


def discounted_returns(
    reward: npt.NDArray[np.floating], filled: npt.NDArray[np.bool_], gamma: float
) -> npt.NDArray[np.float64]:
    """G_t = r_t + gamma G_{t-1} along each row (one episode per row, G_{-1} = 0), zero where not filled.

    A rollout row holds exactly one episode from its first step; an episode cut by the time limit (truncated) ends
    its row, so the running return is reset at every episode start whether the episode terminated or was truncated.
    """
    out = np.zeros(reward.shape, np.float64)
    running = np.zeros(reward.shape[0], np.float64)
    for t in range(reward.shape[1]):
        running = np.where(filled[:, t], gamma * running + reward[:, t].astype(np.float64), 0.0)
        out[:, t] = running
    return out


def _combine(
    count: float, mean: npt.NDArray[np.float64], m2: npt.NDArray[np.float64], values: npt.NDArray[np.float64]
) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Chan et al.'s parallel update of (count, mean, sum of squared deviations) with a batch of rows."""
    n = float(values.shape[0])
    if n == 0:
        return count, mean, m2
    batch_mean = values.mean(axis=0)
    batch_m2 = ((values - batch_mean) ** 2).sum(axis=0)
    total = count + n
    delta = batch_mean - mean
    new_mean = mean + delta * (n / total)
    new_m2 = m2 + batch_m2 + delta**2 * (count * n / total)
    return total, new_mean, new_m2


class RewardScaler:
    """r / std(G) with G the discounted return; `enabled=False` leaves rewards unscaled (scale 1)."""

    def __init__(self, gamma: float, enabled: bool) -> None:
        self.gamma = gamma
        self.enabled = enabled
        self.count = 0.0
        self.mean = 0.0
        self.m2 = 0.0
        self.abs_count = 0.0
        self.abs_reward_sum = 0.0

    def update(self, reward: npt.NDArray[np.floating], filled: npt.NDArray[np.bool_]) -> None:
        """Feed a rollout's (episodes, steps) rewards; one episode per row from its first step."""
        returns = discounted_returns(reward, filled, self.gamma)[filled]
        count, mean, m2 = _combine(self.count, np.array([self.mean]), np.array([self.m2]), returns[:, None])
        self.count, self.mean, self.m2 = count, float(mean[0]), float(m2[0])
        self.abs_count += float(filled.sum())
        self.abs_reward_sum += float(np.abs(reward.astype(np.float64))[filled].sum())

    @property
    def scale(self) -> float:
        """std of the discounted return seen so far (1 while it is disabled, unknown or zero)."""
        if not self.enabled or self.count < 2:
            return 1.0
        std = math.sqrt(self.m2 / self.count)
        return std if std > _MIN_STD else 1.0

    @property
    def reward_unit(self) -> float:
        """Mean |r| per played step of the scaled reward: what the intrinsic coefficients are a share of.

        Until a non-zero reward has been seen it is 1 - gamma, the per-step reward whose discounted sum is one unit
        of the scaled return, so that an exploration bonus exists before the first success of a sparse task.
        """
        if self.abs_reward_sum == 0:
            return 1.0 - self.gamma
        return self.abs_reward_sum / self.abs_count / self.scale

    def state(self) -> dict[str, float]:
        return {
            "count": self.count,
            "mean": self.mean,
            "m2": self.m2,
            "abs_count": self.abs_count,
            "abs_reward_sum": self.abs_reward_sum,
        }

    def load_state(self, state: dict[str, float]) -> None:
        self.count, self.mean, self.m2 = float(state["count"]), float(state["mean"]), float(state["m2"])
        self.abs_count, self.abs_reward_sum = float(state["abs_count"]), float(state["abs_reward_sum"])


class InputNormalizer(nn.Module):
    """clip((x - mean) / std, -clip, clip) per feature; the identity when disabled.

    `shift` and `divisor` (float32 buffers) are what the forward pass and the exported graph use; the float64
    buffers hold the exact running statistics. All are module state, so checkpoints carry them.
    """

    shift: torch.Tensor
    divisor: torch.Tensor
    count: torch.Tensor
    mean64: torch.Tensor
    m2: torch.Tensor

    def __init__(self, size: int, *, enabled: bool, clip: float = 10.0) -> None:
        super().__init__()
        self.enabled = enabled
        self.clip = clip
        self.register_buffer("shift", torch.zeros(size))
        self.register_buffer("divisor", torch.ones(size))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean64", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(size, dtype=torch.float64))

    @torch.no_grad()
    def update(self, values: npt.NDArray[np.floating]) -> None:
        """Feed valid rows (R, size); no-op when disabled."""
        if not self.enabled or values.shape[0] == 0:
            return
        mean64, m2_64 = self.mean64.cpu().numpy(), self.m2.cpu().numpy()  # the statistics are numpy on the host
        count, mean, m2 = _combine(float(self.count), mean64, m2_64, values.astype(np.float64))
        self.count.fill_(count)
        self.mean64.copy_(torch.from_numpy(mean))
        self.m2.copy_(torch.from_numpy(m2))
        std = np.sqrt(m2 / count)
        self.shift.copy_(torch.from_numpy(mean).float())
        self.divisor.copy_(torch.from_numpy(np.where(std > _MIN_STD, std, 1.0)).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        # in place after the first op: the same arithmetic, without two more batch-sized allocations
        return torch.sub(x, self.shift).div_(self.divisor).clamp_(-self.clip, self.clip)
