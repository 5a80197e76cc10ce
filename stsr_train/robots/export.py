"""Export a trained run's type policies for robots: per agent type an ONNX graph and an npz of its weights, plus
``manifest.json``.

``python -m stsr_train export RUN_DIR [--out DIR] [--step N]`` exports the run's latest model version (written by
``retrain-model``) or, without one or with ``--step``, a training checkpoint. It writes, per type, a graph of the type
policy with the recurrent state as explicit input and output and the action mask applied inside the graph (the
interface is described in ``stsr_ros.export_manifest``), and a JSON manifest with sizes, action names, hidden size,
opset, source run, step and model version, scenario and the sha256 of every file. The weights (float32 arrays, no
pickle) are what the robot's default numpy backend runs (``stsr_ros.numpy_policy``); the graph is for onnxruntime and
other runtimes. Nothing is pickled. Each graph and each weights file is checked against the torch policy on random
inputs before the manifest is written, so a directory with a manifest is a verified export.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from stsr_ros.contract import AgentTypeSpec, TeamSpec
from stsr_ros.export_manifest import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    ExportManifest,
    TypePolicyManifest,
    file_sha256,
)
from stsr_ros.numpy_policy import WEIGHT_NAMES, NumpyTypePolicy
from stsr_train.envs import make_env
from stsr_train.errors import PolicyInterfaceError
from stsr_train.method.networks import TypePolicy
from stsr_train.robots.type_policy import type_policies_of
from stsr_train.running.checkpoint import best_checkpoint
from stsr_train.running.rollout import run_episodes
from stsr_train.running.run_dir import load_run

__all__ = [
    "OPSET",
    "GreedyEpisode",
    "MaskedTypePolicy",
    "export_run",
    "export_type_policies",
    "greedy_reference",
    "policy_weights",
]

OPSET = 18
"""ONNX opset of the exported graphs (the torch.export-based exporter's default in torch 2.13)."""
_CHECK_TOLERANCE = 1e-5


class MaskedTypePolicy(nn.Module):
    """A type policy with the greedy decision inside: masked Q (-inf where forbidden), argmax, next hidden state.

    ``argmax`` returns the first index of the largest value in torch, numpy and ONNX alike, which is what makes the
    robot's choice identical to the trainer's greedy choice on ties.
    """

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(
        self, observation: torch.Tensor, last_action: torch.Tensor, action_mask: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        q, hidden_out = self.policy(observation, last_action, hidden)
        masked_q = torch.where(action_mask, q, torch.full_like(q, -math.inf))
        return masked_q, torch.argmax(masked_q, dim=-1), hidden_out


def _example_inputs(
    obs_size: int, n_actions: int, hidden_size: int, batch: int, generator: torch.Generator
) -> tuple[torch.Tensor, ...]:
    observation = torch.randn(batch, obs_size, generator=generator)
    last_action = nn.functional.one_hot(torch.randint(0, n_actions, (batch,), generator=generator), n_actions).to(
        torch.float32
    )
    action_mask = torch.rand(batch, n_actions, generator=generator) < 0.7
    action_mask[:, 0] = True  # at least one allowed action per row, as the simulator guarantees
    hidden = torch.randn(batch, hidden_size, generator=generator)
    return observation, last_action, action_mask, hidden


def _export_graph(model: MaskedTypePolicy, example: tuple[torch.Tensor, ...], path: Path) -> None:
    batch = torch.export.Dim("batch")
    # The exporter warns (through warnings and through its registration logger) about torchvision ops and pytree
    # internals that have nothing to do with this graph; a real failure still raises.
    registration_log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration_log.level
    registration_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model,
                example,
                str(path),
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                opset_version=OPSET,
                dynamo=True,
                external_data=False,
                dynamic_shapes={name: {0: batch} for name in INPUT_NAMES},
                verbose=False,
            )
    finally:
        registration_log.setLevel(level)


def _check_outputs(
    model: MaskedTypePolicy, example: tuple[torch.Tensor, ...], outputs: Sequence[Any], what: str
) -> None:
    """``outputs`` (q, action, hidden_out) of an exported form of ``model`` on ``example`` are the torch module's."""
    q, action, hidden_out = (np.asarray(output) for output in outputs)
    with torch.no_grad():
        q_ref, action_ref, hidden_ref = (t.numpy() for t in model(*example))
    finite = np.isfinite(q_ref)
    error = max(float(np.abs(q[finite] - q_ref[finite]).max()), float(np.abs(hidden_out - hidden_ref).max()))
    if error > _CHECK_TOLERANCE or not np.array_equal(action, action_ref) or not np.array_equal(finite, np.isfinite(q)):
        raise PolicyInterfaceError(
            f"exported {what} differs from the torch policy (max error {error:.3g}, tolerance {_CHECK_TOLERANCE}); "
            "the policy uses an operation that does not export faithfully: report it"
        )


def _check_graph(model: MaskedTypePolicy, example: tuple[torch.Tensor, ...], path: Path, type_name: str) -> None:
    import onnxruntime  # noqa: PLC0415 - onnxruntime only to check the exported graphs

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {name: tensor.numpy() for name, tensor in zip(INPUT_NAMES, example, strict=True)}
    _check_outputs(model, example, session.run(None, feeds), f"graph of type {type_name!r}")


def policy_weights(policy: TypePolicy) -> dict[str, npt.NDArray[np.float32]]:
    """The arrays of a type policy that ``stsr_ros.numpy_policy`` runs: its parameters under their torch names, and
    the frozen normaliser (shift, divisor, clip) when the run normalised observations."""
    state = policy.state_dict()
    arrays = {name: state[name].detach().to(torch.float32).numpy().copy() for name in WEIGHT_NAMES}
    if policy.normalizer.enabled:
        arrays["normalizer.shift"] = policy.normalizer.shift.detach().numpy().copy()
        arrays["normalizer.divisor"] = policy.normalizer.divisor.detach().numpy().copy()
        arrays["normalizer.clip"] = np.asarray(policy.normalizer.clip, dtype=np.float32)
    return arrays


def _write_weights(
    model: MaskedTypePolicy,
    policy: TypePolicy,
    agent_type: AgentTypeSpec,
    path: Path,
    example: tuple[torch.Tensor, ...],
) -> None:
    """Write the weights as an npz (no pickle) and check the numpy policy read back from it against torch."""
    with path.open("wb") as stream:
        np.savez(stream, allow_pickle=False, **policy_weights(policy))
    numpy_policy = NumpyTypePolicy.load(path, agent_type.obs_size, agent_type.n_actions, policy.hidden_size)
    inputs = [tensor.numpy() for tensor in example]
    _check_outputs(model, example, numpy_policy.step(*inputs), f"weights of type {agent_type.name!r}")


def export_type_policies(
    policies: Mapping[str, nn.Module],
    spec: TeamSpec,
    hidden_size: int,
    out_dir: Path,
    *,
    source_run: str,
    source_step: int,
    scenario: str,
    source_model_version: str = "",
    extras: Mapping[str, Any] | None = None,
) -> Path:
    """Write one verified graph per type of ``spec`` and the manifest into ``out_dir``; returns ``out_dir``."""
    missing = [t.name for t in spec.types if t.name not in policies]
    if missing:
        raise PolicyInterfaceError(
            f"no policy for types {missing!r}; the run holds {sorted(policies)!r}: export a run trained on this team"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    stale = out_dir / "manifest.json"
    stale.unlink(missing_ok=True)  # a manifest appears only once every graph is written and verified
    generator = torch.Generator().manual_seed(0)
    entries = []
    for agent_type in spec.types:
        model = MaskedTypePolicy(policies[agent_type.name]).eval()
        example = _example_inputs(agent_type.obs_size, agent_type.n_actions, hidden_size, 4, generator)
        graph_path = out_dir / f"{agent_type.name}.onnx"
        _export_graph(model, example, graph_path)
        check_inputs = _example_inputs(agent_type.obs_size, agent_type.n_actions, hidden_size, 7, generator)
        _check_graph(model, check_inputs, graph_path, agent_type.name)
        policy = policies[agent_type.name]
        weights_path = out_dir / f"{agent_type.name}.npz"
        weights_path.unlink(missing_ok=True)
        if isinstance(policy, TypePolicy):  # any other module exports as a graph only (onnxruntime on the robot)
            _write_weights(model, policy, agent_type, weights_path, check_inputs)
        entries.append(
            TypePolicyManifest(
                type_name=agent_type.name,
                agent_names=agent_type.agent_names,
                obs_size=agent_type.obs_size,
                n_actions=agent_type.n_actions,
                action_names=agent_type.action_names,
                hidden_size=hidden_size,
                safe_action=agent_type.safe_action,
                graph_file=graph_path.name,
                sha256=file_sha256(graph_path),
                weights_file=weights_path.name if weights_path.is_file() else "",
                weights_sha256=file_sha256(weights_path) if weights_path.is_file() else "",
            )
        )
    normalization = {
        name: {
            "mean": policy.normalizer.mean64.tolist(),
            "std": policy.normalizer.divisor.double().tolist(),
            "clip": policy.normalizer.clip,
        }
        for name, policy in policies.items()
        if isinstance(policy, TypePolicy) and policy.normalizer.enabled
    }
    manifest = ExportManifest(
        opset=OPSET,
        source_run=source_run,
        source_step=source_step,
        source_model_version=source_model_version,
        scenario=scenario,
        state_size=spec.state_size,
        episode_limit=spec.episode_limit,
        types=tuple(entries),
        # the graphs apply these themselves (Sub/Div/Clip at the input); recorded for people and other runtimes
        extras={**dict(extras or {}), **({"observation_normalization": normalization} if normalization else {})},
    )
    manifest.write(out_dir)
    return out_dir


def export_run(run_dir: Path, out_dir: Path | None = None, *, step: int | None = None, best: bool = False) -> Path:
    """Export the type policies of a trained run (default ``RUN_DIR/export``); returns the export directory.

    Without ``step`` the run's latest model version (``retrain-model``) is exported when it has one, else its latest
    checkpoint; the manifest names the version in ``source_model_version``. ``best``: the checkpoint of the run's
    best greedy evaluation (the manifest's ``best_eval`` says which evaluation that was).
    """
    run = load_run(run_dir, step, best=best, model_versions=True)
    extras: dict[str, Any] = {"method": run.config.method, "ablations": list(run.config.ablations)}
    extras["seed"] = run.config.seed
    found = best_checkpoint(Path(run_dir) / "checkpoints") if best else None
    if found is not None:
        extras["best_eval"] = found[1].as_dict()
    policies = type_policies_of(run)  # refuses methods without one policy per type
    return export_type_policies(
        policies,
        run.spec,
        run.config.network.hidden_size,
        Path(out_dir) if out_dir is not None else Path(run_dir) / "export",
        source_run=str(Path(run_dir).resolve()),
        source_step=run.step,
        scenario=run.config.scenario,
        source_model_version=run.model_version,
        extras=extras,
    )


@dataclass(frozen=True)
class GreedyEpisode:
    """One offline greedy episode: every agent's action at every step, and the outcome."""

    seed: int
    actions: list[dict[str, int]]
    won: bool
    episode_return: float
    length: int


def greedy_reference(
    run_dir: Path, seeds: Sequence[int], *, step: int | None = None, best: bool = False
) -> list[GreedyEpisode]:
    """The offline greedy evaluation of a run on ``seeds`` (the trainer's own rollout, epsilon 0), with its actions.

    This is what a deployment of the run's export must reproduce action for action (so, like the export, it plays
    the latest model version when the run has one and neither ``step`` nor ``best`` is given).
    """
    run = load_run(run_dir, step, best=best, model_versions=True)
    env = make_env(run.config.scenario, len(seeds), run.config.env_kwargs)
    result = run_episodes(env, run.learner.agent, list(seeds), 0.0, np.random.default_rng(0))
    episodes = []
    for world, seed in enumerate(seeds):
        length = int(result.lengths[world])
        actions = [
            {
                agent: int(result.episodes.actions[t.name][world, k, i])
                for t in run.spec.types
                for i, agent in enumerate(t.agent_names)
            }
            for k in range(length)
        ]
        episodes.append(GreedyEpisode(seed, actions, bool(result.won[world]), float(result.returns[world]), length))
    return episodes
