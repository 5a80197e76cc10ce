"""The forward model of paper Eq. 1, whose representation layers seed the agents' shared layers.

`forward_model.decoder_inputs = "bottleneck"` (default): the decoder learns the agent's type only through z.

    z_i ~ q(z | k_i) = N(mu(k_i), sigma(k_i))          encoder sees only the type k_i (or the identity)
    h_i = shared_layer(adapter(pad(o_i), pad(a_i)))    ONE adapter for every type, on the common padded layout
    s_i = mean_{j != i} action_embed(pad(a_j))          summary of the other agents' actions, one embedding
    o'_i ~ o_i + obs_head(dec(h_i, s_i, z_i))[:obs_{k_i}],  r ~ reward_head(dec(h_i, s_i, z_i))
    L_adv = CE(adversary(reverse_gradient([h_i, s_i])), k_i)          domain-adversarial: [h, s] must not tell k_i

    L_e = E_D[ mean_i ||o'_i_hat - o'_i||^2 + lambda_e (r_hat_i - r)^2 ] + beta * KL(q(z|k) || N(0, I)) + L_adv

The observation head is shared and the error counts each type's real dimensions only (padded dimensions are never
targets). The observation content itself can reveal the type (our simulator's observations have a layout per type;
the padding pattern follows it), so a type adversary reads everything the decoder sees besides z through a gradient
reversal layer: it learns to find the type, the adapter and the action embedding learn to hide it.

`decoder_inputs = "leaky"` (the ablation, the model before issue 27, computed exactly as before):

    h_i = shared_layer(adapter_{k_i}(o_i, a_i)),  s_i = mean_{j != i} action_embed_{k_j}(a_j)
    o'_i ~ o_i + obs_head_{k_i}(dec(h_i, s_i, z_i))     per-type adapter and head: the decoder knows k_i without z

o and a bypass the encoder (unlike an autoencoder). The agent-wise mean (the paper writes a sum) keeps the loss
scale independent of team size; r is the team reward.

Every method takes raw data (as the replay buffer and the robots' bags hold it): observations o and o' are
normalised inside by `obs_normalizers` (the agent network's own, shared by the Learner) and r is divided by
`reward_scale` (the learner's reward scale, a buffer saved with the model), so Eq. 1 is on the scale the RL branch
sees, and a retrain from bags applies what training applied.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 - the torch convention
from torch import nn

from stsr_ros.contract import TeamSpec
from stsr_train.config import ForwardModelConfig, NetworkConfig
from stsr_train.method._batch_ops import active_agents, concat_agents, onehot_actions
from stsr_train.method.networks import TypeAdapter
from stsr_train.method.normalizers import InputNormalizer
from stsr_train.method.replay_buffer import EpisodeBatch

__all__ = ["ForwardModel", "ForwardModelLoss", "Transitions", "reverse_gradient"]


class _ReverseGradient(torch.autograd.Function):
    """Identity forward, gradient times -scale backward (Ganin & Lempitsky 2015, domain-adversarial training)."""

    @staticmethod
    def forward(ctx: typing.Any, x: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx: typing.Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        return -ctx.scale * grad, None


def reverse_gradient(x: torch.Tensor, scale: float) -> torch.Tensor:
    """x unchanged; the gradient that flows back through it is multiplied by -scale."""
    out: torch.Tensor = _ReverseGradient.apply(x, scale)  # type: ignore[no-untyped-call]
    return out


@dataclass
class Transitions:
    """The (o, a, r, o') of every agent in a batch of episodes, with the mask of steps that count."""

    obs: dict[str, torch.Tensor]
    action_onehot: dict[str, torch.Tensor]
    next_obs: dict[str, torch.Tensor]
    reward: torch.Tensor
    valid: torch.Tensor
    normalized: bool = False
    """obs and next_obs already went through the observation normalisers (`ForwardModel.normalize`)."""

    @classmethod
    def from_batch(
        cls, spec: TeamSpec, batch: EpisodeBatch, *, normalized_obs: dict[str, torch.Tensor] | None = None
    ) -> Transitions:
        """The batch's transitions; `normalized_obs`: the batch's observations (M, T + 1, ...) already normalised
        (the learner normalises a batch once for every network that reads it)."""
        active = active_agents(spec, {k: v[:, :-1] for k, v in batch.avail.items()})
        obs = batch.obs if normalized_obs is None else normalized_obs
        # contiguous once here, so that every later row selection (sample_steps, select_rows) is a gather of the
        # rows it needs rather than a copy of the whole strided slice first
        return cls(
            obs={k: v[:, :-1].contiguous() for k, v in obs.items()},
            action_onehot=onehot_actions(spec, batch.actions),
            next_obs={k: v[:, 1:].contiguous() for k, v in obs.items()},
            reward=batch.reward,
            valid=active & batch.filled.unsqueeze(-1),
            normalized=normalized_obs is not None,
        )

    def sample_steps(self, count: int) -> Transitions:
        """At most `count` random (episode, step) rows that hold a valid agent, as a (count, 1, ...) batch."""
        rows = self.valid_rows()
        if rows.numel() > count:
            rows = rows[torch.randperm(rows.numel())[:count]]
        return self.select_rows(rows)

    def valid_rows(self) -> torch.Tensor:
        """Indices into the flattened (episode, step) axis of the rows that hold at least one valid agent."""
        return torch.nonzero(self.valid.flatten(0, 1).any(dim=-1)).squeeze(-1)

    def select_rows(self, rows: torch.Tensor) -> Transitions:
        """The given flattened (episode, step) rows as a (len(rows), 1, ...) batch."""

        def pick(x: torch.Tensor) -> torch.Tensor:
            return x.flatten(0, 1)[rows].unsqueeze(1)

        return Transitions(
            obs={k: pick(v) for k, v in self.obs.items()},
            action_onehot={k: pick(v) for k, v in self.action_onehot.items()},
            next_obs={k: pick(v) for k, v in self.next_obs.items()},
            reward=pick(self.reward),
            valid=pick(self.valid),
            normalized=self.normalized,
        )

    def episode_slice(self, start: int, stop: int) -> Transitions:
        """Episodes (first axis) start..stop, as views."""
        return Transitions(
            obs={k: v[start:stop] for k, v in self.obs.items()},
            action_onehot={k: v[start:stop] for k, v in self.action_onehot.items()},
            next_obs={k: v[start:stop] for k, v in self.next_obs.items()},
            reward=self.reward[start:stop],
            valid=self.valid[start:stop],
            normalized=self.normalized,
        )


@dataclass
class ForwardModelLoss:
    total: torch.Tensor
    prediction: torch.Tensor
    kl: torch.Tensor
    adversary: torch.Tensor | None = None
    """Cross-entropy of the type adversary on the decoder's non-z inputs (bottleneck only)."""
    adversary_accuracy: torch.Tensor | None = None
    """Share of valid agents whose type the adversary found (bottleneck only)."""
    context: torch.Tensor | None = None
    """What the decoder saw besides z, [h_i, s_i] (M, T, N, C), detached: what the type probe reads."""


class ForwardModel(nn.Module):
    """Type-conditioned encoder, common representation, observation and reward decoders (Eq. 1)."""

    agent_identity: torch.Tensor
    agent_type: torch.Tensor
    reward_scale: torch.Tensor

    def __init__(self, spec: TeamSpec, network: NetworkConfig, config: ForwardModelConfig) -> None:
        super().__init__()
        self.spec = spec
        self.config = config
        self.bottleneck = config.decoder_inputs == "bottleneck"
        self.obs_size = max(t.obs_size for t in spec.types)  # the common padded layout (bottleneck)
        self.n_actions = max(t.n_actions for t in spec.types)
        if self.bottleneck:
            self.adapter = TypeAdapter(self.obs_size, self.n_actions, network.embed_size)
        else:
            self.adapters = nn.ModuleDict(
                {t.name: TypeAdapter(t.obs_size, t.n_actions, network.embed_size) for t in spec.types}
            )
        self.shared_layer = nn.Linear(network.embed_size, network.latent_size)
        type_index = [i for i, t in enumerate(spec.types) for _ in range(t.n_agents)]
        identity = type_index if config.encoder_condition == "type" else list(range(spec.n_agents))
        self.n_identities = max(identity) + 1
        self.register_buffer("agent_identity", torch.tensor(identity, dtype=torch.long), persistent=False)
        self.register_buffer("agent_type", torch.tensor(type_index, dtype=torch.long), persistent=False)
        self.encoder = nn.Sequential(nn.Linear(self.n_identities, 32), nn.ReLU(), nn.Linear(32, 2 * config.z_size))
        self.context_size = network.latent_size + network.embed_size
        in_size = self.context_size + config.z_size
        self.decoder = nn.Sequential(
            nn.Linear(in_size, config.decoder_size),
            nn.ReLU(),
            nn.Linear(config.decoder_size, config.decoder_size),
            nn.ReLU(),
        )
        if self.bottleneck:
            self.obs_head = nn.Linear(config.decoder_size, self.obs_size)
        else:
            self.obs_heads = nn.ModuleDict({t.name: nn.Linear(config.decoder_size, t.obs_size) for t in spec.types})
        self.reward_head = nn.Linear(config.decoder_size, 1)
        if self.bottleneck:
            self.type_adversary = nn.Sequential(
                nn.Linear(self.context_size, config.adversary_size),
                nn.ReLU(),
                nn.Linear(config.adversary_size, len(spec.types)),
            )
        # identity until the Learner hands over the agent network's normalisers and its reward scale
        self.obs_normalizers = nn.ModuleDict({t.name: InputNormalizer(t.obs_size, enabled=False) for t in spec.types})
        self.register_buffer("reward_scale", torch.ones(()))

    def _normalized(self, type_name: str, obs: torch.Tensor) -> torch.Tensor:
        normalized: torch.Tensor = self.obs_normalizers[type_name](obs)
        return normalized

    def normalize(self, data: Transitions) -> Transitions:
        """data with its observations through the normalisers (unchanged if that was done already)."""
        if data.normalized:
            return data
        return dataclasses.replace(
            data,
            obs={k: self._normalized(k, v) for k, v in data.obs.items()},
            next_obs={k: self._normalized(k, v) for k, v in data.next_obs.items()},
            normalized=True,
        )

    def _adapter(self, type_name: str) -> TypeAdapter:
        return typing.cast(TypeAdapter, self.adapter if self.bottleneck else self.adapters[type_name])

    def type_adapter_state(self, type_name: str) -> dict[str, torch.Tensor]:
        """The adapter of one type as a state dict of the agent network's `TypeAdapter(obs_t, A_t)`: the per-type
        adapter (leaky), or the shared adapter's columns of the type's real dimensions (bottleneck), the same function
        as the shared adapter on the type's padded input."""
        if not self.bottleneck:
            return {k: v.clone() for k, v in self.adapters[type_name].state_dict().items()}
        agent_type = self.spec[type_name]
        return {
            "obs_embed.weight": self.adapter.obs_embed.weight[:, : agent_type.obs_size].detach().clone(),
            "obs_embed.bias": self.adapter.obs_embed.bias.detach().clone(),
            "action_embed.weight": self.adapter.action_embed.weight[:, : agent_type.n_actions].detach().clone(),
        }

    def _embed(self, type_name: str, obs: torch.Tensor, action_onehot: torch.Tensor) -> torch.Tensor:
        """adapter(o, a) of one type's agents; with the shared adapter, on the weight columns the type's features
        meet: the same function as on inputs zero-padded to the common layout, without building them."""
        if not self.bottleneck:
            embed: torch.Tensor = self.adapters[type_name](obs, action_onehot)
            return embed
        obs_weight = self.adapter.obs_embed.weight[:, : obs.shape[-1]]
        action_weight = self.adapter.action_embed.weight[:, : action_onehot.shape[-1]]
        return F.relu(F.linear(obs, obs_weight, self.adapter.obs_embed.bias) + F.linear(action_onehot, action_weight))

    def _action_embed(self, type_name: str, action_onehot: torch.Tensor) -> torch.Tensor:
        adapter = self._adapter(type_name)
        if not self.bottleneck:
            embed: torch.Tensor = adapter.action_embed(action_onehot)
            return embed
        return F.linear(action_onehot, adapter.action_embed.weight[:, : action_onehot.shape[-1]])

    # ----- encoder -----
    def encode(self) -> tuple[torch.Tensor, torch.Tensor]:
        """mu, log-variance of q(z | identity) for every identity: (n_identities, z)."""
        stats = self.encoder(torch.eye(self.n_identities, device=self.reward_scale.device))
        mu, log_var = stats.chunk(2, dim=-1)
        return mu, log_var.clamp(-8.0, 4.0)

    def type_latents(self) -> torch.Tensor:
        """The mean z of each type: (K, z) (with identity conditioning, the mean over the type's agents)."""
        mu, _ = self.encode()
        per_agent = mu[self.agent_identity]
        k = len(self.spec.types)
        sums = torch.zeros(k, mu.shape[-1], device=mu.device).index_add_(0, self.agent_type, per_agent)
        counts = torch.bincount(self.agent_type, minlength=k).clamp_min(1).unsqueeze(-1)
        return sums / counts

    def sample_z(self, leading: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised z of every agent (*leading, N, z) and KL(q(z|k) || N(0, I)), mean over identities."""
        mu, log_var = self.encode()
        kl = 0.5 * (mu.pow(2) + log_var.exp() - 1.0 - log_var).sum(dim=-1).mean()
        mu_a, std_a = mu[self.agent_identity], (0.5 * log_var[self.agent_identity]).exp()
        # drawn by the CPU generator on every device: the one a checkpoint saves, so a resume draws the same noise
        noise = torch.randn(*leading, *mu_a.shape).to(mu_a.device)
        return mu_a + std_a * noise, kl

    # ----- representation and decoders -----
    def representation(
        self, obs: dict[str, torch.Tensor], action_onehot: dict[str, torch.Tensor], *, normalized: bool = False
    ) -> torch.Tensor:
        """The predictor branch of the common representation: (..., N, latent). `normalized`: obs already went
        through the normalisers."""
        embed = concat_agents(
            self.spec,
            {n: self._embed(n, obs[n] if normalized else self._normalized(n, obs[n]), action_onehot[n]) for n in obs},
            agent_dim=-2,
        )
        return F.relu(self.shared_layer(embed))

    def context(
        self, obs: dict[str, torch.Tensor], action_onehot: dict[str, torch.Tensor], *, normalized: bool = False
    ) -> torch.Tensor:
        """What the decoder sees besides z: [h_i, s_i] (..., N, latent + embed)."""
        h = self.representation(obs, action_onehot, normalized=normalized)
        own_action = concat_agents(
            self.spec,
            {t.name: self._action_embed(t.name, action_onehot[t.name]) for t in self.spec.types},
            agent_dim=-2,
        )
        n = self.spec.n_agents
        others = (own_action.sum(dim=-2, keepdim=True) - own_action) / max(n - 1, 1)
        return torch.cat([h, others], dim=-1)

    def decoded_features(self, context: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The decoder's output d_i (..., N, decoder_size): the features the read-outs predict from once z is in
        (with the bottleneck, what Fig. 8's type clusters are read on; docs/METHOD.md)."""
        decoded: torch.Tensor = self.decoder(torch.cat([context, z], dim=-1))
        return decoded

    def _obs_head_of(self, type_name: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(weight, bias) of the read-out of one type's next observation: its own head (leaky), or the shared head's
        rows of the type's real dimensions (bottleneck: padded dimensions are never predicted nor counted)."""
        if not self.bottleneck:
            head = typing.cast(nn.Linear, self.obs_heads[type_name])
            return head.weight, head.bias
        size = self.spec[type_name].obs_size
        return self.obs_head.weight[:size], self.obs_head.bias[:size]

    def predict(
        self, obs: dict[str, torch.Tensor], context: torch.Tensor, z: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Predicted next observation per type (..., n_t, obs_t), normalised, and reward (..., N) on the learner's
        scale, given z (..., N, z)."""
        decoded = self.decoded_features(context, z)
        next_obs, offset = {}, 0
        for t in self.spec.types:
            part = decoded[..., offset : offset + t.n_agents, :]
            weight, bias = self._obs_head_of(t.name)
            next_obs[t.name] = self._normalized(t.name, obs[t.name]) + F.linear(part, weight, bias)
            offset += t.n_agents
        return next_obs, self.reward_head(decoded).squeeze(-1)

    def prediction_errors(
        self, data: Transitions, z: torch.Tensor, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Per-agent error ||o'_hat - o'||^2 + lambda_e (r_hat - r)^2, (M, T, N); the term inside Eqs. 1-3."""
        data = self.normalize(data)
        if context is None:
            context = self.context(data.obs, data.action_onehot, normalized=True)
        return self._errors(data, self.decoder(torch.cat([context, z], dim=-1)))

    def prediction_errors_for_latents(
        self, data: Transitions, latents: torch.Tensor, context: torch.Tensor
    ) -> torch.Tensor:
        """`prediction_errors` for K fixed latents at once: latents (K, N, z) -> errors (K, M, T, N).

        latents[k, i] is the z given to agent i in the k-th evaluation. The decoder's first layer is linear in
        [context, z], so its context part is computed once and each latent only adds a (N, D) shift: the same
        function as K calls of `prediction_errors`, at about the cost of one first layer instead of K. Likewise the
        observation error ||o_n + W d + b - o'_n||^2 is taken as ||W d - (o'_n - o_n - b)||^2, its target formed once.
        """
        data = self.normalize(data)
        first = typing.cast(nn.Linear, self.decoder[0])
        split = context.shape[-1]
        base = F.linear(context, first.weight[:, :split])  # (M, T, N, D)
        shift = F.linear(latents, first.weight[:, split:], first.bias)  # (K, N, D)
        count = latents.shape[0]
        shift = shift.view(count, *([1] * (context.dim() - 2)), *shift.shape[1:])
        second = typing.cast(nn.Linear, self.decoder[2])  # decoder = Linear, ReLU, Linear, ReLU
        hidden = (base.unsqueeze(0) + shift).relu_()  # in place: these tensors are large, allocation costs
        decoded = F.linear(hidden, second.weight, second.bias).relu_()  # (K, M, T, N, D)
        obs_error, offset = {}, 0
        for t in self.spec.types:
            weight, bias = self._obs_head_of(t.name)
            residual = data.next_obs[t.name] - data.obs[t.name] - bias  # what W d must predict
            part = decoded[..., offset : offset + t.n_agents, :]
            obs_error[t.name] = (F.linear(part, weight) - residual).pow_(2).sum(-1)
            offset += t.n_agents
        return self._error_total(data, obs_error, decoded)

    def _errors(self, data: Transitions, decoded: torch.Tensor) -> torch.Tensor:
        """Errors from the decoder output (..., N, D) on normalised data; leading dims beyond data's broadcast."""
        obs_error, offset = {}, 0
        for t in self.spec.types:
            part = decoded[..., offset : offset + t.n_agents, :]
            if self.bottleneck:
                weight, bias = self._obs_head_of(t.name)
                predicted = data.obs[t.name] + F.linear(part, weight, bias)
            else:
                predicted = data.obs[t.name] + self.obs_heads[t.name](part)
            obs_error[t.name] = (predicted - data.next_obs[t.name]).pow(2).sum(-1)
            offset += t.n_agents
        return self._error_total(data, obs_error, decoded)

    def _error_total(
        self, data: Transitions, obs_error: dict[str, torch.Tensor], decoded: torch.Tensor
    ) -> torch.Tensor:
        """Observation errors per type plus lambda_e times the reward error, in team agent order."""
        predicted_reward: torch.Tensor = self.reward_head(decoded).squeeze(-1)
        reward_error = (predicted_reward - (data.reward / self.reward_scale).unsqueeze(-1)).pow(2)
        errors: torch.Tensor = concat_agents(self.spec, obs_error, agent_dim=-1)
        return errors + self.config.reward_loss_weight * reward_error

    def loss(self, data: Transitions) -> ForwardModelLoss:
        """Eq. 1 with the KL term, averaged over the valid (agent, step) pairs; with the bottleneck, plus the type
        adversary's cross-entropy on the decoder's non-z inputs through the gradient reversal layer."""
        z, kl = self.sample_z(tuple(data.valid.shape[:-1]))
        data = self.normalize(data)
        context = self.context(data.obs, data.action_onehot, normalized=True)
        errors = self.prediction_errors(data, z, context)
        valid = data.valid.float()
        prediction = (errors * valid).sum() / valid.sum().clamp_min(1.0)
        if not self.bottleneck:
            return ForwardModelLoss(prediction + self.config.kl_weight * kl, prediction, kl, context=context.detach())
        # every agent through the adversary, the invalid ones weighted 0: no boolean indexing (data-dependent shapes)
        logits = self.type_adversary(reverse_gradient(context, self.config.adversary_weight))  # (..., N, K)
        labels = self.agent_type.expand(data.valid.shape)
        per_agent = F.cross_entropy(logits.flatten(0, -2), labels.flatten(), reduction="none").view(labels.shape)
        count = valid.sum().clamp_min(1.0)
        adversary = (per_agent * valid).sum() / count
        accuracy = ((logits.detach().argmax(dim=-1) == labels).float() * valid).sum() / count
        total = prediction + self.config.kl_weight * kl + adversary
        return ForwardModelLoss(total, prediction, kl, adversary, accuracy, context.detach())
