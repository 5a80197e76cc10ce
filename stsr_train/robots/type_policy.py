"""The stable per-type policy interface of a trained run (what the exporter and the robots consume).

    policies = load_type_policies("runs/2s3z-stsr-s0")          # {"stalker": module, "zealot": module}
    q, hidden = policies["stalker"](obs, last_action_onehot, hidden)
    meta = load_policy_metadata("runs/2s3z-stsr-s0")            # spec, hidden size, action names, source step

Each module's ``forward(obs[B, obs_t] float32, last_action_onehot[B, n_actions_t] float32, hidden[B, H] float32)``
returns ``(q[B, n_actions_t], hidden_out[B, H])``; the caller masks unavailable actions and starts episodes with a
zero hidden state. Only methods that learn one policy per type (STSR and its ablations) have this interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from torch import nn

from stsr_ros.contract import TeamSpec
from stsr_train.errors import PolicyInterfaceError
from stsr_train.running.run_dir import LoadedRun, load_run

__all__ = ["PolicyMetadata", "load_policy_metadata", "load_type_policies", "type_policies_of"]


@dataclass(frozen=True)
class PolicyMetadata:
    """What a consumer of the type policies needs besides the weights."""

    spec: TeamSpec
    hidden_size: int
    action_names: dict[str, tuple[str, ...]]
    source_step: int
    scenario: str
    method: str
    run_dir: str


def type_policies_of(run: LoadedRun) -> dict[str, nn.Module]:
    if run.config.layout != "type":
        raise PolicyInterfaceError(
            f"run {str(run.run_dir)!r} was trained with method={run.config.method!r}, which has no per-type policy "
            "(one network shared by all agents with an agent id, or one per agent); per-type policies exist for "
            "method 'stsr' and its ablations: train one with --method stsr"
        )
    return {t.name: run.learner.agent.type_policy(t.name).eval() for t in run.spec.types}


def load_type_policies(run_dir: Path | str, step: int | None = None) -> dict[str, nn.Module]:
    """type name -> policy module of the run at checkpoint `step` (None: latest). Raises PolicyInterfaceError."""
    return type_policies_of(load_run(run_dir, step))


def load_policy_metadata(run_dir: Path | str, step: int | None = None) -> PolicyMetadata:
    run = load_run(run_dir, step)
    type_policies_of(run)  # same refusal for methods without per-type policies
    return PolicyMetadata(
        spec=run.spec,
        hidden_size=run.config.network.hidden_size,
        action_names={t.name: t.action_names for t in run.spec.types},
        source_step=run.step,
        scenario=run.config.scenario,
        method=run.config.method,
        run_dir=str(run.run_dir),
    )
