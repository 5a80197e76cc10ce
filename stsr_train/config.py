"""Typed configuration of a training run: defaults live here, presets only override them.

One `TrainConfig` describes a run completely; it is written to the run directory as `config.json` and read back on
resume. Every method (STSR, its ablations and the baselines) is a value of `method` and `ablations`, not a different
code path.
"""

from __future__ import annotations

import dataclasses
import json
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from stsr_train.errors import ConfigError
from stsr_train.typed_data import Rule, build_dataclass, choice_error, field_errors, read_json, rule

if TYPE_CHECKING:
    import torch

__all__ = [
    "ABLATIONS",
    "EVAL_SEED",
    "FIELD_CLASSES",
    "IDENTITY",
    "METHODS",
    "POSITIVE",
    "PRESETS",
    "RUN_TIME",
    "Device",
    "ExplorationConfig",
    "ForwardModelConfig",
    "IntrinsicConfig",
    "LearnerConfig",
    "NetworkConfig",
    "NormalizationConfig",
    "Rule",
    "TrainConfig",
    "apply_preset",
    "build_dataclass",
    "config_from_dict",
    "config_to_dict",
    "fields_of_class",
    "file_name_part",
    "flat_config",
    "load_config",
    "resolve_device",
    "resolve_threads",
    "save_config",
    "set_dotted",
]

Method = Literal["stsr", "qmix", "vdn", "iql", "independent"]
Ablation = Literal["no-repr-learning", "no-repr-update", "no-re", "no-rd", "no-hard-sharing", "leaky-decoder"]
MixerKind = Literal["qmix", "vdn", "none"]
Device = Literal["cpu", "cuda", "auto"]
Layout = Literal["type", "shared", "agent"]

METHODS: tuple[str, ...] = get_args(Method)
ABLATIONS: tuple[str, ...] = get_args(Ablation)
EVAL_SEED = 1_000_000
"""Seed of the first greedy evaluation episode (then +1, ...): the trainer's evaluations and `eval`'s default."""


def file_name_part(scenario: str) -> str:
    """A scenario name, .json path or import path as one part of a file name (run directories, eval files)."""
    return scenario.replace(":", "_").replace("/", "_").replace(".", "_")


# ----- what a field is to a run: its class, as field metadata (a field with none is a learning hyperparameter) -----
IDENTITY: dict[str, bool] = {"identity": True}
"""Says which run it is or where it writes (scenario, method, seed, budget, run directory, evaluation schedule), not
how it learns: a campaign's declared hyperparameters leave it out (each run sets its own)."""
RUN_TIME: dict[str, bool] = {"run_time": True}
"""How or where this process runs, not what it learns (threads, device, progress bar, run directory; the budget,
which a resume may extend): it may differ between an interrupted run and its resume."""
FIELD_CLASSES = ("identity", "run_time")
"""The metadata keys above. A field with neither (every field of the nested configs unless marked) is a
hyperparameter: a campaign declares it, and a resume must keep it."""


# ----- what values a field takes, as field metadata too: the builder and `validate` check each one (typed_data) -----
POSITIVE = rule(lambda v: v >= 1, "must be a positive integer; give 1 or more")
COUNT = rule(lambda v: v >= 0, "must be >= 0")
"""A count or weight where 0 is meaningful (no pretraining, no warm-up, a switched-off term)."""
GREATER_THAN_ZERO = rule(lambda v: v > 0, "must be > 0")
UNIT_INTERVAL = rule(lambda v: 0.0 <= v <= 1.0, "must lie in [0.0, 1.0]")
SEED_MAX = 2**31 - 1
SEED = rule(
    lambda v: 0 <= v <= SEED_MAX,
    f"is outside 0..{SEED_MAX} (2**31-1), the seeds numpy, torch and the envs all accept; give a non-negative "
    "integer below 2**31",
)
"""A non-negative 31-bit seed fits numpy's SeedSequence, torch.manual_seed and 32-bit env RNGs alike."""
THREADS = rule(lambda v: v >= 0, "must be 0 (automatic) or a positive integer")
SCALE_STEPS = rule(lambda v: v >= 0, "must be >= 0 (0: the scale is never fixed)")


@dataclass
class NetworkConfig:
    """Sizes of the agent network (adapter -> shared layer -> GRU trunk -> Q head) and of the mixer."""

    embed_size: int = field(default=64, metadata=POSITIVE)
    """Width of the shared observation/action space the per-type adapters map into."""
    latent_size: int = field(default=64, metadata=POSITIVE)
    """Width of the shared representation layer (the layer copied from the forward model)."""
    hidden_size: int = field(default=64, metadata=POSITIVE)
    """GRU hidden size; also the `hidden[B, H]` of the exported per-type policies."""
    mixer_embed_size: int = field(default=32, metadata=POSITIVE)
    """QMIX mixing-network width."""
    hypernet_embed_size: int = field(default=64, metadata=POSITIVE)
    """Hidden width of the QMIX hypernetworks that read the global state."""


@dataclass
class ForwardModelConfig:
    """The forward model of paper Eq. 1 (STSR only): type-conditioned encoder, observation and reward decoders."""

    z_size: int = field(default=8, metadata=POSITIVE)
    """Size of the Gaussian latent z given by the type (or identity) encoder."""
    decoder_size: int = field(default=128, metadata=POSITIVE)
    """Hidden width of the observation/reward decoder."""
    encoder_condition: Literal["type", "agent"] = "type"
    """What the encoder sees: the agent's type (default, the paper's choice for STSR) or its identity."""
    reward_loss_weight: float = field(default=1.0, metadata=COUNT)
    """lambda_e of Eq. 1: weight of the squared reward error against the next-observation error."""
    kl_weight: float = field(default=1e-3, metadata=COUNT)
    """Weight of KL(q(z|type) || N(0, I))."""
    lr: float = field(default=1e-3, metadata=GREATER_THAN_ZERO)
    """Adam learning rate of the predictor branch."""
    pretrain_episodes: int = field(default=64, metadata=COUNT)
    """Random-action episodes collected before RL; they go into the replay buffer and are reused by RL."""
    pretrain_updates: int = field(default=200, metadata=COUNT)
    """Gradient steps on Eq. 1 before RL starts."""
    batch_size: int = field(default=32, metadata=POSITIVE)
    """Episodes per forward-model pretraining update (during RL it trains on the RL batch)."""
    steps_per_update: int = field(default=512, metadata=POSITIVE)
    """(episode, step) rows of all agents drawn from the batch for one Eq. 1 update (bounds its cost)."""
    decoder_inputs: Literal["bottleneck", "leaky"] = "bottleneck"
    """What the decoder learns the agent's type from. bottleneck: only z (one shared adapter and observation head
    on the common padded layout, plus a type adversary with gradient reversal on the decoder's other inputs; the
    paper's section 4.1). leaky: the model before issue 27 (per-type adapter and head, so the type reaches the
    decoder without z), kept as an ablation and for runs written before it."""
    adversary_weight: float = field(default=10.0, metadata=COUNT)
    """bottleneck: scale of the reversed gradient from the type adversary into the adapter and action embedding
    (how hard they are pushed to hide the type); 0 trains the adversary but leaves the representation alone. Eq. 1's
    error is summed over ~60-130 observation features, so its gradient dwarfs a cross-entropy's: at 1 the adapter
    kept the type (adversary 0.83 against chance 0.61 on 2s3z), at 10 the linear probe was within 0.05 of chance
    after 1000 updates and z was used most (type_error_ratio 1.29; 0: 1.19, 50: 1.17; docs/METHOD.md)."""
    adversary_size: int = field(default=64, metadata=POSITIVE)
    """bottleneck: hidden width of the type adversary (an MLP, stronger than the linear probe that checks it)."""
    type_probe: bool = True
    """Train a linear type probe on the side (detached, its own optimiser) on what the decoder sees besides z and
    log its accuracy (`type_probe_accuracy`, next to `type_probe_chance`) and `type_error_ratio` every update."""
    type_probe_lr: float = field(default=1e-2, metadata=GREATER_THAN_ZERO)
    """Adam learning rate of the linear type probe."""


@dataclass
class IntrinsicConfig:
    """Intrinsic rewards of paper Eqs. 2-4 and their decaying, bounded coefficients (STSR only)."""

    exploration_coef: float = field(default=0.05, metadata=COUNT)
    """lambda_e of Eq. 4 at the start of training: weight of the normalised novelty reward r_e."""
    distinction_coef: float = field(default=0.02, metadata=COUNT)
    """lambda_d of Eq. 4 at the start of training: weight of the type-distinguishability reward r_d."""
    other_type_weight: float = field(default=1.0, metadata=COUNT)
    """lambda_h of Eq. 3: weight of the other types' prediction error against the own type's."""
    schedule: Literal["linear", "exponential"] = "linear"
    """How the coefficients decay with env steps: linearly to zero, or halving every `decay_steps / 4`."""
    decay_fraction: float = field(default=0.5, metadata=UNIT_INTERVAL)
    """Fraction of the budget over which the coefficients decay (linear: reach zero there)."""
    novelty_clip: float = field(default=5.0, metadata=GREATER_THAN_ZERO)
    """r_e is divided by its running mean and clipped to [0, novelty_clip] so that it stays bounded."""
    novelty_momentum: float = field(default=0.99, metadata=UNIT_INTERVAL)
    """Momentum of the running mean that normalises r_e."""
    relative_to_reward: bool = True
    """Coefficients are shares of the scaled extrinsic reward's mean |r| per step (0.05 = a 5 % exploration bonus);
    off: absolute weights as in the paper's Eq. 4."""


@dataclass
class NormalizationConfig:
    """What puts the env's reward and inputs on a known scale, for every method alike (docs/METHOD.md)."""

    scale_reward: bool = True
    """Divide the extrinsic reward by the std of the discounted return before the TD target (and Eq. 1)."""
    reward_scale_steps: int = field(default=50_000, metadata=SCALE_STEPS)
    """Env steps over which that std is estimated; then it stays fixed. A scale that keeps growing with the policy's
    returns keeps shrinking the TD targets under the Q values already learned (measured on 2s3z: docs/TRAINING.md);
    fixed after a warm-up it is still proportional to the env's reward scale. 0: never fixed."""
    observations: bool = True
    """Per-type running normalisation of observations; the statistics are frozen into the exported graphs."""
    state: bool = True
    """Running normalisation of the global state the mixer (and its hypernetworks) read."""
    clip: float = field(default=10.0, metadata=GREATER_THAN_ZERO)
    """Normalised observations and states are clipped to [-clip, clip]."""


@dataclass
class LearnerConfig:
    """Value decomposition learner: TD targets, optimiser, target network, replay."""

    gamma: float = field(default=0.99, metadata=UNIT_INTERVAL)
    """Discount factor."""
    td_lambda: float = field(default=0.6, metadata=UNIT_INTERVAL)
    """lambda of TD(lambda) targets; 0 gives one-step targets."""
    double_q: bool = True
    """Pick the bootstrap action with the online network, evaluate it with the target network."""
    optimizer: Literal["adam", "rmsprop"] = "adam"
    """Optimiser of the RL branch (agent network + mixer)."""
    lr: float = field(default=1e-3, metadata=GREATER_THAN_ZERO)
    """Learning rate of the RL branch."""
    grad_clip: float = field(default=10.0, metadata=GREATER_THAN_ZERO)
    """Gradient-norm clip of the RL branch."""
    target_update_interval: int = field(default=20, metadata=POSITIVE)
    """Copy online -> target every this many updates (used when target_tau is 0); 20 updates = 160 episodes."""
    target_tau: float = field(default=0.0, metadata=UNIT_INTERVAL)
    """Soft target update rate per learner update; 0 selects the periodic copy."""
    batch_size: int = field(default=32, metadata=POSITIVE)
    """Episodes per learner update."""
    buffer_episodes: int = field(default=1000, metadata=POSITIVE)
    """Replay capacity in episodes (oldest overwritten first)."""
    updates_per_rollout: int = field(default=2, metadata=POSITIVE)
    """Learner updates after each batched rollout of `num_worlds` episodes (default: one per 8 episodes)."""
    explode_threshold: float = field(default=1e6, metadata=GREATER_THAN_ZERO)
    """A TD loss or gradient norm above this (or NaN) stops training with TrainingDivergedError."""
    q_check_ratio: float = field(default=10.0, metadata=GREATER_THAN_ZERO)
    """Warn once (log line + metrics.csv q_warning) when mean |Q_tot| and the batch's mean |observed discounted
    return| differ by more than this factor."""
    q_check_after_steps: int = field(default=50_000, metadata=COUNT)
    """Env steps of warm-up before the Q check applies (Q starts near zero; the returns do not)."""


@dataclass
class ExplorationConfig:
    """Epsilon-greedy exploration over the masked actions."""

    epsilon_start: float = field(default=1.0, metadata=UNIT_INTERVAL)
    """Epsilon at the first RL step."""
    epsilon_finish: float = field(default=0.05, metadata=UNIT_INTERVAL)
    """Epsilon after annealing."""
    epsilon_anneal_steps: int = field(default=50_000, metadata=COUNT)
    """Env steps (summed over worlds) over which epsilon goes linearly from start to finish."""


@dataclass
class TrainConfig:
    """A complete training run."""

    scenario: str = field(default="2s3z", metadata=IDENTITY)
    """Scenario name for `stsr_train.envs.make_env`, or an import path `module:factory` returning a TeamEnv."""
    method: Method = field(default="stsr", metadata=IDENTITY)
    """stsr | qmix | vdn | iql | independent."""
    ablations: tuple[Ablation, ...] = field(default=(), metadata=IDENTITY)
    """STSR ablations: no-repr-learning, no-repr-update, no-re, no-rd, no-hard-sharing, leaky-decoder (the forward
    model before issue 27, as `forward_model.decoder_inputs='leaky'`: the grid's way to name that line)."""
    budget_steps: int = field(default=300_000, metadata=IDENTITY | RUN_TIME | POSITIVE)
    """Env steps to train for, summed over worlds (random-action pretraining steps included)."""
    seed: int = field(default=0, metadata=IDENTITY | SEED)
    """Seed of torch, numpy and of every episode; the same seed on the same machine gives the same run."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of make_env, as JSON on the command line, e.g. {"agent_types": {"scout": ["a_0"]}}."""
    run_dir: str = field(default="", metadata=IDENTITY | RUN_TIME)
    """Where the run writes; empty means runs/<scenario>-<method>-s<seed>."""
    num_worlds: int = field(default=16, metadata=POSITIVE)
    """Worlds stepped in parallel by one batched env; one batched forward pass per step."""
    eval_interval_steps: int = field(default=20_000, metadata=IDENTITY | POSITIVE)
    """Greedy evaluation every this many env steps."""
    eval_episodes: int = field(default=32, metadata=IDENTITY | POSITIVE)
    """Greedy evaluation episodes (played as one batched rollout)."""
    eval_seed: int = field(default=EVAL_SEED, metadata=SEED)
    """Base seed of evaluation episodes; the same episodes are played at every evaluation."""
    checkpoint_interval_steps: int = field(default=50_000, metadata=POSITIVE)
    """Checkpoint every this many env steps (and at the end)."""
    log_interval_steps: int = field(default=5_000, metadata=POSITIVE)
    """A metrics.csv row every this many env steps."""
    checkpoint_replay: bool = field(default=True, metadata=RUN_TIME)
    """Save the replay buffer with the latest checkpoint, so that an interrupted run resumes exactly as it would have
    continued (about 0.2 GB for 3s5z's 1000 episodes; a finished run deletes it). Off: a resume refills one batch."""
    torch_threads: int = field(default=1, metadata=RUN_TIME | THREADS)
    """torch threads of the learner updates (rollouts always run on one, stsr_train.running.rollout). 1 is robust; 2
    made an update 1.3-1.5x faster on an idle 2-core machine but 9x slower while one other busy process ran (threads
    spin waiting for each other; docs/TRAINING.md#speed). 0 = $OMP_NUM_THREADS if set, else the usable cores
    (at most 4)."""
    device: Device = field(default="cpu", metadata=RUN_TIME)
    """Where the networks, the learner updates, the rollouts and the evaluation run: cpu, cuda, or auto = cuda if
    torch.cuda.is_available() else cpu. cuda without a usable GPU stops with a ConfigError. A run-time choice like
    torch_threads: checkpoints hold CPU tensors, so a run trained on a GPU resumes, evaluates and exports on a CPU."""
    progress: bool = field(default=True, metadata=IDENTITY | RUN_TIME)
    """Show a tqdm progress bar."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """Agent network and mixer sizes."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """TD learner."""
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    """Epsilon-greedy schedule."""
    forward_model: ForwardModelConfig = field(default_factory=ForwardModelConfig)
    """Forward model (STSR only)."""
    intrinsic: IntrinsicConfig = field(default_factory=IntrinsicConfig)
    """Intrinsic rewards (STSR only)."""
    normalization: NormalizationConfig = field(default_factory=NormalizationConfig)
    """Reward scaling and input normalisation (every method)."""

    # ----- what the method means, derived from method + ablations -----
    @property
    def layout(self) -> Layout:
        """How agents map to networks: one per type, one shared by all (padded + id), one per agent."""
        if self.method == "stsr":
            return "type"
        if self.method == "independent":
            return "agent"
        return "shared"

    @property
    def share_trunk(self) -> bool:
        """Hard parameter sharing of the shared layer + GRU across the network groups."""
        return self.method == "stsr" and "no-hard-sharing" not in self.ablations

    @property
    def mixer(self) -> MixerKind:
        if self.method == "vdn":
            return "vdn"
        if self.method == "iql":
            return "none"
        return "qmix"

    @property
    def uses_forward_model(self) -> bool:
        return self.method == "stsr"

    @property
    def decoder_inputs(self) -> Literal["bottleneck", "leaky"]:
        """The forward model the run trains: `forward_model.decoder_inputs`, or leaky under the leaky-decoder
        ablation."""
        return "leaky" if "leaky-decoder" in self.ablations else self.forward_model.decoder_inputs

    @property
    def init_from_forward_model(self) -> bool:
        return self.uses_forward_model and "no-repr-learning" not in self.ablations

    @property
    def update_representation(self) -> bool:
        """False for no-repr-update: shared layers frozen at the pretrained values, forward model not trained in RL."""
        return "no-repr-update" not in self.ablations

    @property
    def use_exploration_reward(self) -> bool:
        return self.uses_forward_model and "no-re" not in self.ablations and self.intrinsic.exploration_coef > 0

    @property
    def use_distinction_reward(self) -> bool:
        return self.uses_forward_model and "no-rd" not in self.ablations and self.intrinsic.distinction_coef > 0

    def resolved_run_dir(self) -> Path:
        if self.run_dir:
            return Path(self.run_dir)
        suffix = "".join(f"-{a}" for a in self.ablations)
        return Path("runs") / f"{file_name_part(self.scenario)}-{self.method}{suffix}-s{self.seed}"

    def validate(self) -> TrainConfig:
        """Raise ConfigError naming the field, its value and the allowed values; return self when valid.

        Each field's own rule is its type (a Literal's values, int, float, bool, str) and its metadata's ``Rule``
        (``stsr_train.typed_data``); what is checked here is what relates fields to each other.
        """
        errors = field_errors(self)
        if errors:
            raise ConfigError(errors[0])
        if self.ablations and self.method != "stsr":
            raise ConfigError(
                f"ablations={list(self.ablations)!r} given with method={self.method!r}; ablations switch off parts of "
                "STSR, so use them only with method='stsr'"
            )
        if len(set(self.ablations)) != len(self.ablations):
            raise ConfigError(f"ablations={list(self.ablations)!r} repeats a value; give each ablation once")
        if not self.scenario:
            raise ConfigError(
                "scenario='' is empty; give a scenario name (e.g. '2s3z') or an import path 'module:factory'"
            )
        if self.learner.batch_size > self.learner.buffer_episodes:
            raise ConfigError(
                f"learner.batch_size={self.learner.batch_size!r} exceeds learner.buffer_episodes="
                f"{self.learner.buffer_episodes!r}; the buffer must hold at least one batch"
            )
        return self


# Automatic thread count at most this: an update's products (a few hundred rows each) gain little from more threads.
# Only 1 and 2 threads were measured (docs/TRAINING.md); 4 is a cap, not a measured optimum.
AUTO_THREADS_CAP = 4


def resolve_threads(torch_threads: int) -> int:
    """What `torch_threads` stands for: itself, or for 0 $OMP_NUM_THREADS, else the usable cores (capped)."""
    if torch_threads > 0:
        return torch_threads
    given = os.environ.get("OMP_NUM_THREADS", "")
    if given.isdigit() and int(given) > 0:
        return int(given)
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(usable, AUTO_THREADS_CAP))


def resolve_device(device: str) -> torch.device:
    """The torch.device that `TrainConfig.device` stands for on this machine; ConfigError for cuda without a GPU."""
    import torch  # noqa: PLC0415 - a config is read and validated without torch

    _check_choice("device", device, get_args(Device))
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"device={device!r} needs a CUDA GPU, but torch.cuda.is_available() is False here (torch "
            f"{torch.__version__}, CUDA build {torch.version.cuda!r}); use --device cpu, or --device auto to take a "
            "GPU only where there is one, or run on a machine with a GPU and a CUDA build of torch"
        )
    return torch.device(device)


def _check_choice(name: str, value: object, allowed: tuple[str, ...]) -> None:
    error = choice_error(name, value, allowed)
    if error is not None:
        raise ConfigError(error)


# ----- presets: per-scenario overrides of the defaults above (never the only copy of a default) -----
PRESETS: dict[str, dict[str, Any]] = {
    "1s1z_vs_1z": {
        "budget_steps": 20_000,
        "num_worlds": 16,
        "eval_interval_steps": 5_000,
        "eval_episodes": 16,
        "log_interval_steps": 1_000,
        "exploration.epsilon_anneal_steps": 10_000,
    },
    "2s3z": {"budget_steps": 500_000},
    "3s5z": {"budget_steps": 300_000},
    "3s5z_vs_3s6z": {"budget_steps": 1_000_000, "exploration.epsilon_anneal_steps": 100_000},
}


def apply_preset(config: TrainConfig, scenario: str | None = None) -> TrainConfig:
    """Return a copy of `config` with the preset of `scenario` (default: config.scenario) applied, if one exists."""
    overrides = PRESETS.get(scenario if scenario is not None else config.scenario, {})
    data = config_to_dict(config)
    for dotted, value in overrides.items():
        set_dotted(data, dotted, value)
    return config_from_dict(data)


def set_dotted(data: dict[str, Any], path: str | typing.Sequence[str], value: Any) -> None:
    """Set ``data[a][b]... = value`` for the dotted key ``"a.b"`` (or the key path ``["a", "b"]``) of a nested dict."""
    *parents, last = path.split(".") if isinstance(path, str) else path
    node = data
    for part in parents:
        node = node[part]
    node[last] = value


def flat_config(config: TrainConfig) -> dict[str, Any]:
    """The config as dotted keys (``learner.lr``), tuples as lists, ``env_kwargs`` whole (its keys are the env's)."""
    flat: dict[str, Any] = {}

    def walk(prefix: str, data: dict[str, Any]) -> None:
        for key, value in data.items():
            if isinstance(value, dict) and key != "env_kwargs":
                walk(f"{prefix}{key}.", value)
            else:
                flat[prefix + key] = list(value) if isinstance(value, tuple) else value

    walk("", config_to_dict(config))
    return flat


def fields_of_class(field_class: str, cls: type[Any] = TrainConfig, prefix: str = "") -> frozenset[str]:
    """Dotted names of the fields marked ``field_class`` (one of ``FIELD_CLASSES``) in ``cls`` and its nested
    configs."""
    if field_class not in FIELD_CLASSES:
        raise ConfigError(f"field class {field_class!r} is not one of {FIELD_CLASSES!r}")
    hints = typing.get_type_hints(cls)
    names: set[str] = set()
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            names |= fields_of_class(field_class, hint, f"{prefix}{f.name}.")
        elif f.metadata.get(field_class):
            names.add(prefix + f.name)
    return frozenset(names)


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    data = dataclasses.asdict(config)
    data["ablations"] = list(config.ablations)
    return data


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Build a TrainConfig from a (possibly partial) nested dict; an unknown key or a value that breaks its field's
    type or rule is a ConfigError naming it (``validate`` adds the rules between fields)."""
    return build_dataclass(TrainConfig, data, what="config field")


def save_config(config: TrainConfig, path: Path) -> None:
    path.write_text(json.dumps(config_to_dict(config), indent=2, sort_keys=True) + "\n")


def load_config(path: Path) -> TrainConfig:
    """A run's config.json. A run written before reward scaling and input normalisation existed (no
    `normalization` section) is read with them off, which is how it was trained; one written before the type
    bottleneck (no `forward_model.decoder_inputs`) with the leaky forward model and no type probe, likewise."""
    data = read_json(path, "run config")
    if not isinstance(data, dict):
        raise ConfigError(f"run config {path} holds {type(data).__name__}, not a JSON object of config fields")
    forward_model = data.get("forward_model") if isinstance(data, dict) else None
    if isinstance(forward_model, dict) and "decoder_inputs" not in forward_model:
        forward_model["decoder_inputs"] = "leaky"
        forward_model.setdefault("type_probe", False)
    if isinstance(data, dict) and "normalization" not in data:
        data["normalization"] = {"scale_reward": False, "observations": False, "state": False}
        intrinsic = data.setdefault("intrinsic", {})
        if isinstance(intrinsic, dict):
            intrinsic.setdefault("relative_to_reward", False)
    return config_from_dict(data)
