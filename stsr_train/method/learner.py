"""The learner: every method's networks, and the STSR training step (`Learner.train_step`) in one function.

Baselines are the same step with parts switched off by configuration: no forward model and no intrinsic rewards
(QMIX, VDN, IQL, independent), a VDN sum or no mixer at all (IQL). Reward scaling and input normalisation
(`TrainConfig.normalization`) are the same for every method: the trainer feeds each rollout to `observe`.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import nn

from stsr_ros.contract import TeamSpec
from stsr_train.config import TrainConfig
from stsr_train.errors import TrainingDivergedError
from stsr_train.method._batch_ops import concat_agents, last_action_onehot
from stsr_train.method.forward_model import ForwardModel, ForwardModelLoss, Transitions
from stsr_train.method.intrinsic import IntrinsicRewards, NoveltyNormalizer, compute_intrinsic_rewards
from stsr_train.method.mixers import Mixer, build_mixer
from stsr_train.method.networks import AgentNetwork
from stsr_train.method.normalizers import InputNormalizer, RewardScaler
from stsr_train.method.replay_buffer import EpisodeArrays, EpisodeBatch, EpisodeBuffer
from stsr_train.method.schedules import intrinsic_coef_at
from stsr_train.method.type_probe import TypeProbe

__all__ = ["Learner", "observed_returns", "td_lambda_targets"]

_MASKED_Q = -1e9
# floor of the |Q| vs |return| comparison, in units of the TD target (scale-free with normalization.scale_reward):
# keeps a batch with returns of ~0 from counting as an infinite mismatch
_Q_CHECK_FLOOR = 0.01
_log = logging.getLogger(__name__)


@torch.no_grad()
def td_lambda_targets(
    *,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    filled: torch.Tensor,
    next_values: torch.Tensor,
    gamma: float,
    td_lambda: float,
) -> torch.Tensor:
    """TD(lambda) returns G_t = r_t + gamma (1 - d_t) [(1 - lambda) V(s_{t+1}) + lambda G_{t+1}].

    reward, terminated, filled: (M, T, 1) or broadcastable; next_values (M, T, X): V(s_{t+1}) from the target
    network. G_{t+1} is replaced by V(s_{t+1}) when step t+1 was not played, so an episode cut by the time limit
    bootstraps from its last observation, while `terminated` stops the bootstrap. lambda = 0 gives one-step targets.
    A target carries no gradient (semi-gradient TD).
    """
    # G_t = a_t + c_t G_{t+1}: everything that does not depend on G is computed for all steps at once, which leaves
    # one fused multiply-add per step (the step-by-step form took ~10 small ops per step)
    steps = next_values.shape[1]
    continues = gamma * (1.0 - terminated.float())  # gamma (1 - d_t)
    played_next = torch.zeros_like(filled, dtype=next_values.dtype)
    played_next[:, :-1] = filled[:, 1:].to(next_values.dtype)  # step t+1 was played; never past the last step
    follow = td_lambda * played_next  # weight of G_{t+1} in the bootstrap
    base = reward + continues * (1.0 - follow) * next_values  # r_t + gamma (1 - d_t) (1 - lambda p_{t+1}) V
    factor = (continues * follow).expand_as(base).contiguous()
    base = base.contiguous()
    targets = torch.empty_like(base)
    targets[:, steps - 1] = base[:, steps - 1]
    for t in range(steps - 2, -1, -1):
        torch.addcmul(base[:, t], factor[:, t], targets[:, t + 1], out=targets[:, t])
    return targets


@torch.no_grad()
def observed_returns(
    *, reward: torch.Tensor, terminated: torch.Tensor, filled: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Discounted return from each step, (M, T, 1) inputs: Monte Carlo to the end of the episode, and for an episode
    cut by the time limit, plus the tail it would have had at its own mean reward per step, r_mean gamma^k / (1 -
    gamma) after its last step.

    The TD targets bootstrap at the time limit, so a correct Q_tot values the states beyond it: without the tail it
    would sit ~10x from the truncated return on a dense-reward task (25 steps, gamma 0.99). The tail comes from the
    observed rewards only, never from a value estimate, so a diverging Q still stands out. No tail when gamma is 1.
    """
    rate = (reward * filled).sum(dim=1, keepdim=True) / filled.sum(dim=1, keepdim=True).clamp_min(1.0)  # (M, 1, 1)
    tail = rate / (1.0 - gamma) if gamma < 1.0 else torch.zeros_like(rate)
    return td_lambda_targets(
        reward=reward,
        terminated=terminated,
        filled=filled,
        next_values=tail.expand_as(filled).to(reward.dtype),  # used only after the last step, unless terminated
        gamma=gamma,
        td_lambda=1.0,
    )


class Learner:
    """Agent network (RL branch), mixer, target copies, and for STSR the forward model (predictor branch).

    Every module lives on `device` (the trainer passes `resolve_device(config.device)`); batches are moved there by
    the update itself, and the statistics of `observe` stay numpy on the host.
    """

    def __init__(self, spec: TeamSpec, config: TrainConfig, device: torch.device | None = None) -> None:
        self.spec = spec
        self.config = config
        self.device = device if device is not None else torch.device("cpu")
        norm = config.normalization
        self.agent = AgentNetwork(
            spec,
            config.layout,
            config.share_trunk,
            config.network,
            normalize_observations=norm.observations,
            clip=norm.clip,
        )
        self.state_normalizer = InputNormalizer(spec.state_size, enabled=norm.state, clip=norm.clip)
        self.reward_scaler = RewardScaler(config.learner.gamma, norm.scale_reward)
        self.mixer: Mixer | None = build_mixer(
            config.mixer,
            spec.n_agents,
            spec.state_size,
            config.network.mixer_embed_size,
            config.network.hypernet_embed_size,
        )
        # the leaky-decoder ablation is forward_model.decoder_inputs='leaky' (config.decoder_inputs resolves both)
        forward_model_config = dataclasses.replace(config.forward_model, decoder_inputs=config.decoder_inputs)
        self.forward_model = (
            ForwardModel(spec, config.network, forward_model_config) if config.uses_forward_model else None
        )
        if self.forward_model is not None:
            self.forward_model.obs_normalizers = self.agent.obs_normalizers  # Eq. 1 sees what the agents see
        # on the device before the target copies and the optimisers are made, so that these follow it
        for module in (self.agent, self.state_normalizer, self.mixer, self.forward_model):
            if module is not None:
                module.to(self.device)
        self.forward_model_optimizer = (
            torch.optim.Adam(self.forward_model.parameters(), lr=config.forward_model.lr)
            if self.forward_model is not None
            else None
        )
        self.target_agent = copy.deepcopy(self.agent)
        self.target_agent.obs_normalizers = self.agent.obs_normalizers  # one set of statistics for both
        self.target_mixer = copy.deepcopy(self.mixer)
        self.optimizer = self._make_optimizer()
        # the mechanism check of the type bottleneck (issue 27); zero-initialised, so it draws no random numbers
        self.type_probe: TypeProbe | None = None
        self.type_probe_optimizer: torch.optim.Optimizer | None = None
        if self.forward_model is not None and config.forward_model.type_probe:
            self.type_probe = TypeProbe(self.forward_model.context_size, len(spec.types)).to(self.device)
            self.type_probe_optimizer = torch.optim.Adam(
                self.type_probe.parameters(), lr=config.forward_model.type_probe_lr
            )
        self.novelty = NoveltyNormalizer(config.intrinsic.novelty_momentum, config.intrinsic.novelty_clip)
        self.updates = 0
        self.q_warned = False

    # ----- parameters -----
    def representation_parameters(self) -> Iterator[nn.Parameter]:
        """The agent's shared basis: adapters and shared layers (what the forward model initialises)."""
        yield from self.agent.adapters.parameters()
        for trunk in self.agent.trunks.values():
            yield from trunk.shared_layer.parameters()  # type: ignore[union-attr]

    def rl_parameters(self) -> list[nn.Parameter]:
        params = [p for p in self.agent.parameters() if p.requires_grad]
        if self.mixer is not None:
            params += list(self.mixer.parameters())
        return params

    def _make_optimizer(self) -> torch.optim.Optimizer:
        cfg = self.config.learner
        if cfg.optimizer == "rmsprop":
            return torch.optim.RMSprop(self.rl_parameters(), lr=cfg.lr, alpha=0.99, eps=1e-5)
        return torch.optim.Adam(self.rl_parameters(), lr=cfg.lr)

    def modules(self) -> dict[str, nn.Module]:
        """Every module whose state a checkpoint holds."""
        out: dict[str, nn.Module] = {
            "agent": self.agent,
            "target_agent": self.target_agent,
            "state_normalizer": self.state_normalizer,
        }
        if self.mixer is not None and self.target_mixer is not None:
            out["mixer"], out["target_mixer"] = self.mixer, self.target_mixer
        if self.forward_model is not None:
            out["forward_model"] = self.forward_model
        if self.type_probe is not None:
            out["type_probe"] = self.type_probe
        return out

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        out = {"optimizer": self.optimizer}
        if self.forward_model_optimizer is not None:
            out["forward_model_optimizer"] = self.forward_model_optimizer
        if self.type_probe_optimizer is not None:
            out["type_probe_optimizer"] = self.type_probe_optimizer
        return out

    # ----- what a checkpoint's state.json holds of the learner (its tensors: `modules`, `optimizers`) -----
    def state(self) -> dict[str, Any]:
        return {
            "updates": self.updates,
            "novelty": self.novelty.state(),
            "reward_scale": self.reward_scaler.state(),
            "q_warned": self.q_warned,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore `state()`: a checkpoint from before reward scaling has no reward_scale (its run has scaling off),
        one from before the Q check no q_warned."""
        self.updates = int(state["updates"])
        self.novelty.load_state(state["novelty"])
        if "reward_scale" in state:
            self.reward_scaler.load_state(state["reward_scale"])
        self.q_warned = bool(state.get("q_warned", False))

    # ----- reward and input statistics (every method) -----
    def observe(self, episodes: EpisodeArrays, *, update_reward_scale: bool = True) -> None:
        """Update the reward scale (while `update_reward_scale`) and the observation/state statistics with a training
        rollout's episodes. Observations count where the step was played and the agent acts (not dead); the state
        where played.
        """
        filled = episodes.filled
        if update_reward_scale:
            self.reward_scaler.update(episodes.reward, filled)
        played_obs = {name: obs[:, :-1] for name, obs in episodes.obs.items()}
        for t in self.spec.types:
            avail = episodes.avail[t.name][:, :-1]
            acts = avail[..., 1:].any(axis=-1) if t.n_actions > 1 else avail[..., 0]
            self.agent.obs_normalizer(t.name).update(played_obs[t.name][acts & filled[:, :, None]])
        self.state_normalizer.update(episodes.state[:, :-1][filled])
        if self.forward_model is not None:
            self.forward_model.reward_scale.fill_(self.reward_scaler.scale)

    def scaled_reward(self, batch: EpisodeBatch) -> torch.Tensor:
        """The extrinsic reward on the known scale: r / std(discounted return) (r unchanged when scaling is off)."""
        return batch.reward / self.reward_scaler.scale

    # ----- STSR: representation learning before RL (section 4.1) -----
    def forward_model_update(self, data: Transitions) -> float:
        """One Adam step of the predictor branch on Eq. 1 (and one of the type probe, when there is one)."""
        loss, _ = self._forward_model_step(data)
        return float(loss.prediction.detach())

    def _forward_model_step(self, data: Transitions) -> tuple[ForwardModelLoss, dict[str, float]]:
        """The Eq. 1 step on a random subset of the batch's rows; its loss and the type probe's figures."""
        if self.forward_model is None or self.forward_model_optimizer is None:
            raise RuntimeError(f"method={self.config.method!r} has no forward model; only 'stsr' trains one")
        sample = data.sample_steps(self.config.forward_model.steps_per_update)
        loss = self.forward_model.loss(sample)
        self.forward_model_optimizer.zero_grad()
        loss.total.backward()  # type: ignore[no-untyped-call]
        nn.utils.clip_grad_norm_(self.forward_model.parameters(), self.config.learner.grad_clip)
        self.forward_model_optimizer.step()
        assert loss.context is not None
        return loss, self._probe_step(loss.context, sample)

    def _probe_step(self, context: torch.Tensor, sample: Transitions) -> dict[str, float]:
        """The type probe's accuracy on the decoder's non-z inputs of `sample`'s valid agents, then its step."""
        if self.type_probe is None or self.type_probe_optimizer is None or self.forward_model is None:
            return {}
        labels = self.forward_model.agent_type.expand(sample.valid.shape)[sample.valid]
        result = self.type_probe.fit_step(context[sample.valid], labels, self.type_probe_optimizer)
        return {"type_probe_accuracy": result.accuracy, "type_probe_chance": result.chance}

    def _mechanism_without_update(self, data: Transitions) -> dict[str, float]:
        """no-repr-update: the probe and the error ratio on the batch's first rows (the model is not trained, and
        no random numbers are drawn, so the ablation's run is what it was before the probe existed)."""
        assert self.forward_model is not None
        sample = data.select_rows(data.valid_rows()[: self.config.forward_model.steps_per_update])
        with torch.no_grad():
            context = self.forward_model.context(sample.obs, sample.action_onehot, normalized=sample.normalized)
        return self._probe_step(context, sample)

    def _type_error_ratio(self, data: Transitions, intrinsic: IntrinsicRewards | None) -> float:
        """From the intrinsic pass when it computed every type's errors (r_d); otherwise on at most
        steps_per_update of the batch's first rows (no random numbers drawn)."""
        assert self.forward_model is not None
        if intrinsic is not None and not math.isnan(intrinsic.type_error_ratio):
            return intrinsic.type_error_ratio
        if len(self.spec.types) < 2:
            return math.nan
        sample = data.select_rows(data.valid_rows()[: self.config.forward_model.steps_per_update])
        uniform = torch.full(sample.valid.shape, 1.0 / self.spec.n_agents, device=self.device)
        return compute_intrinsic_rewards(self.forward_model, sample, uniform, 1.0, True).type_error_ratio

    def pretrain_forward_model(self, buffer: EpisodeBuffer, rng: np.random.Generator) -> list[float]:
        """Train Eq. 1 on the random-action episodes in the buffer, then seed the agent's shared basis from it."""
        cfg = self.config.forward_model
        losses = []
        batch_size = min(cfg.batch_size, len(buffer))
        for _ in range(cfg.pretrain_updates if batch_size else 0):
            batch = buffer.sample(batch_size, rng).to(self.device)
            losses.append(self.forward_model_update(Transitions.from_batch(self.spec, batch)))
        if self.config.init_from_forward_model:
            self.initialise_from_forward_model()
        self.enter_rl_phase()
        return losses

    def enter_rl_phase(self) -> None:
        """The learner as RL trains it, after representation pretraining: with ablation no-repr-update the shared
        basis is frozen (and the RL optimiser rebuilt without it). `pretrain_forward_model` ends here; a learner that
        loads a run's checkpoint (resume, evaluation, export) enters the phase first, so that its optimiser matches
        the saved one. Entering twice changes nothing."""
        frozen = not self.config.update_representation and self.forward_model is not None
        if frozen and any(p.requires_grad for p in self.representation_parameters()):
            self.freeze_representation()

    def freeze_representation(self) -> None:
        """Ablation no-repr-update: the shared basis keeps its initial values; the RL optimiser skips it."""
        for p in self.representation_parameters():
            p.requires_grad_(False)
        self.optimizer = self._make_optimizer()

    def initialise_from_forward_model(self) -> None:
        """Copy the forward model's representation (adapters + shared layer) into the RL branch: two branches. With
        the bottleneck, each type's adapter gets the shared adapter's columns of that type's real dimensions."""
        assert self.forward_model is not None
        for network in (self.agent, self.target_agent):
            for t in self.spec.types:
                network.adapters[t.name].load_state_dict(self.forward_model.type_adapter_state(t.name))
            for trunk in network.trunks.values():
                trunk.shared_layer.load_state_dict(self.forward_model.shared_layer.state_dict())  # type: ignore[union-attr]

    # ----- the training step -----
    def train_step(self, batch: EpisodeBatch, env_step: int) -> dict[str, float]:
        """One STSR update from a batch of episodes: predictor branch, intrinsic rewards, TD update of the RL branch."""
        spec, cfg = self.spec, self.config
        batch = batch.to(self.device)
        rows = batch.batch_size
        obs = self.agent.normalize(batch.obs)  # once for every network that reads the batch
        # the predictor branch's view of the batch (STSR only)
        data = Transitions.from_batch(spec, batch, normalized_obs=obs) if self.forward_model is not None else None
        filled = batch.filled.float().unsqueeze(-1)  # (M, T, 1)
        state = self.state_normalizer(batch.state)
        metrics: dict[str, float] = {}

        # 1. Predictor branch keeps learning Eq. 1 during RL (unless the representation is frozen by ablation).
        if data is not None and cfg.update_representation:
            fm_loss, probe = self._forward_model_step(data)
            metrics["forward_model_loss"] = float(fm_loss.prediction.detach())
            if fm_loss.adversary is not None and fm_loss.adversary_accuracy is not None:
                metrics["type_adversary_loss"] = float(fm_loss.adversary.detach())
                metrics["type_adversary_accuracy"] = float(fm_loss.adversary_accuracy)
            metrics.update(probe)
        elif data is not None:
            metrics.update(self._mechanism_without_update(data))

        # 2. Extrinsic reward on a known scale; intrinsic rewards from the predictor branch, weighted by the mixer's
        #    p_i^m: Eq. 4 with decaying coefs that are shares of the scaled reward's mean |r| per step.
        #    Once both coefficients have decayed to zero (linear schedule) the rewards weigh nothing: not computed.
        extrinsic = self.scaled_reward(batch)
        reward = extrinsic
        metrics["reward_scale"] = self.reward_scaler.scale
        decay_steps = cfg.intrinsic.decay_fraction * cfg.budget_steps
        coef_e = intrinsic_coef_at(env_step, cfg.intrinsic.exploration_coef, decay_steps, cfg.intrinsic.schedule)
        coef_d = intrinsic_coef_at(env_step, cfg.intrinsic.distinction_coef, decay_steps, cfg.intrinsic.schedule)
        weighed = (cfg.use_exploration_reward and coef_e > 0.0) or (cfg.use_distinction_reward and coef_d > 0.0)
        intrinsic: IntrinsicRewards | None = None
        if self.forward_model is not None and data is not None and weighed:
            with torch.no_grad():
                weights = (
                    self.mixer.agent_weights(state[:, :-1])
                    if self.mixer is not None
                    else torch.full(data.valid.shape, 1.0 / spec.n_agents, device=self.device)
                )
            intrinsic = compute_intrinsic_rewards(
                self.forward_model, data, weights, cfg.intrinsic.other_type_weight, cfg.use_distinction_reward
            )
            r_e = self.novelty(intrinsic.exploration, batch.filled.float())
            r_d = intrinsic.distinction
            unit = self.reward_scaler.reward_unit if cfg.intrinsic.relative_to_reward else 1.0
            bonus = unit * (
                (coef_e * r_e if cfg.use_exploration_reward else torch.zeros_like(r_e))
                + (coef_d * r_d if cfg.use_distinction_reward else 0.0)
            )
            reward = extrinsic + bonus
            task = float((extrinsic.abs() * batch.filled).sum())
            metrics["intrinsic_ratio"] = float((bonus.abs() * batch.filled).sum()) / task if task > 0 else math.nan
            played = batch.filled.float().sum().clamp_min(1.0)
            metrics["r_e"] = float((intrinsic.exploration * batch.filled).sum() / played)
            metrics["r_d"] = float((r_d * batch.filled).sum() / played)
            metrics["coef_e"], metrics["coef_d"] = coef_e, coef_d
        if self.forward_model is not None and data is not None and self.type_probe is not None:
            # does z carry the type? error with the other types' z over error with the own z (issue 27)
            metrics["type_error_ratio"] = self._type_error_ratio(data, intrinsic)

        # 3. RL branch: Q of every agent over the whole episode, hidden state carried from step 0.
        last_action = last_action_onehot(spec, batch.actions)
        q_values, _ = self.agent(obs, last_action, self.agent.initial_hidden(rows), normalized=True)
        chosen = concat_agents(
            spec,
            {
                t.name: q_values[t.name][:, :-1].gather(-1, batch.actions[t.name].unsqueeze(-1)).squeeze(-1)
                for t in spec.types
            },
        )  # (M, T, N)

        # 4. Double-Q bootstrap values V_i(s_{t+1}) over each agent's available actions.
        with torch.no_grad():
            target_q, _ = self.target_agent(obs, last_action, self.target_agent.initial_hidden(rows), normalized=True)
            next_values = {}
            for t in spec.types:
                avail = batch.avail[t.name]
                selector = q_values[t.name] if cfg.learner.double_q else target_q[t.name]
                best = selector.detach().masked_fill(~avail, _MASKED_Q).argmax(dim=-1, keepdim=True)
                next_values[t.name] = target_q[t.name].gather(-1, best).squeeze(-1)
            agent_next = concat_agents(spec, next_values)[:, 1:]  # (M, T, N): V_i at s_{t+1}

            # 5. Mix into Q_tot (QMIX / VDN) or keep per-agent values (IQL).
            target_values = (
                self.target_mixer(agent_next, state[:, 1:]) if self.target_mixer is not None else agent_next
            )  # (M, T, 1) or (M, T, N)
        q_taken = self.mixer(chosen, state[:, :-1]) if self.mixer is not None else chosen

        # 6. TD(lambda) targets: bootstrap through truncation, not through termination.
        targets = td_lambda_targets(
            reward=reward.unsqueeze(-1),
            terminated=batch.terminated.unsqueeze(-1),
            filled=filled,
            next_values=target_values,
            gamma=cfg.learner.gamma,
            td_lambda=cfg.learner.td_lambda,
        )

        # 7. Masked TD loss and a clipped update of the RL branch; refuse to apply a diverged step.
        td_error = (q_taken - targets) * filled
        loss = td_error.pow(2).sum() / (filled.sum() * td_error.shape[-1]).clamp_min(1.0)
        self.optimizer.zero_grad()
        loss.backward()
        grad_norm = float(nn.utils.clip_grad_norm_(self.rl_parameters(), cfg.learner.grad_clip))
        loss_value = float(loss.detach())
        limit = cfg.learner.explode_threshold
        if not (math.isfinite(loss_value) and math.isfinite(grad_norm)) or loss_value > limit or grad_norm > limit:
            raise TrainingDivergedError(
                f"TD loss={loss_value!r}, gradient norm={grad_norm!r} at update {self.updates} (env step {env_step}): "
                f"NaN/inf or above learner.explode_threshold={limit!r}; the update was not applied. Lower learner.lr, "
                "check the env rewards, or raise the threshold"
            )
        self.optimizer.step()
        self.updates += 1

        # 8. Target networks: periodic copy or soft update.
        self._update_targets()

        played = filled.sum().clamp_min(1.0)
        metrics.update(self._q_check(q_taken.detach(), reward, batch, filled, env_step))
        metrics.update(
            td_loss=loss_value,
            grad_norm=grad_norm,
            q_taken_mean=float((q_taken.detach() * filled).sum() / (played * q_taken.shape[-1])),
            target_mean=float((targets * filled).sum() / (played * targets.shape[-1])),
            reward_total_mean=float((reward * batch.filled).sum() / played),
        )
        return metrics

    def _q_check(
        self, q_taken: torch.Tensor, reward: torch.Tensor, batch: EpisodeBatch, filled: torch.Tensor, env_step: int
    ) -> dict[str, float]:
        """Mean Q_tot against the batch's observed discounted return of the same reward (`observed_returns`); warns
        once when, after the warm-up, their magnitudes differ by more than q_check_ratio."""
        cfg = self.config.learner
        observed = observed_returns(
            reward=reward.unsqueeze(-1), terminated=batch.terminated.unsqueeze(-1), filled=filled, gamma=cfg.gamma
        )
        played = filled.sum().clamp_min(1.0)
        q_abs = float((q_taken.abs() * filled).sum() / (played * q_taken.shape[-1]))
        return_abs = float((observed.abs() * filled).sum() / played)
        ratio = (max(q_abs, return_abs) + _Q_CHECK_FLOOR) / (min(q_abs, return_abs) + _Q_CHECK_FLOOR)
        mismatch = env_step >= cfg.q_check_after_steps and ratio > cfg.q_check_ratio
        if mismatch and not self.q_warned:
            self.q_warned = True
            _log.warning(
                "mean |Q_tot|=%.4g and mean |observed discounted return|=%.4g differ by %.1fx (> learner.q_check_ratio="
                "%r) at env step %d: the value estimates are off the return scale; check the reward scale "
                "(normalization.scale_reward), learner.lr and the intrinsic coefficients (warned once per run)",
                q_abs,
                return_abs,
                ratio,
                cfg.q_check_ratio,
                env_step,
            )
        return {
            "q_tot_mean": float((q_taken * filled).sum() / (played * q_taken.shape[-1])),
            "return_mean": float((observed * filled).sum() / played),
            "q_return_ratio": ratio,
            "q_warning": float(mismatch),
        }

    def _update_targets(self) -> None:
        tau = self.config.learner.target_tau
        pairs: list[tuple[nn.Module, nn.Module]] = [(self.agent, self.target_agent)]
        if self.mixer is not None and self.target_mixer is not None:
            pairs.append((self.mixer, self.target_mixer))
        if tau > 0:
            with torch.no_grad():
                for online, target in pairs:
                    for p, tp in zip(online.parameters(), target.parameters(), strict=True):
                        tp.lerp_(p, tau)
        elif self.updates % self.config.learner.target_update_interval == 0:
            for online, target in pairs:
                target.load_state_dict(online.state_dict())
