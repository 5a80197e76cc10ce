"""Greedy evaluation of a saved run, on its own scenario or zero-shot on a scenario with more units (paper 5.3.1).

Transfer copies type policies: the target team is built with the same per-type modules (adapters, trunk, heads are
keyed by type name), so every new agent of a type runs that type's policy. This needs per-type policies (STSR); the
baselines' single network takes an agent id of the trained team size and cannot be copied to a larger team.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from stsr_ros.contract import TeamSpec
from stsr_train.config import Device, resolve_device
from stsr_train.envs import make_env
from stsr_train.errors import PolicyInterfaceError
from stsr_train.method.learner import Learner
from stsr_train.running.run_dir import load_run, scenario_to_play
from stsr_train.running.trainer import evaluate_learner

__all__ = ["evaluate_run"]


def evaluate_run(
    run_dir: Path | str,
    *,
    scenario: str | None = None,
    episodes: int = 32,
    seed: int | None = None,
    step: int | None = None,
    best: bool = False,
    model_versions: bool = False,
    num_worlds: int = 32,
    trust_run: bool = False,
    device: Device = "cpu",
) -> dict[str, Any]:
    """Win rate and mean return of greedy play over `episodes` seeds starting at `seed` (None: the run's own
    `eval_seed`, the seeds of its training evaluations; `EVAL_SEED` unless the run chose another). The one greedy
    evaluation of a saved run: `eval` and `bag-report --compare` call it.

    `best`: play the checkpoint of the run's best greedy evaluation during training (`checkpoints/best.json`).
    `model_versions`: without `step` or `best`, play the run's latest model version (``retrain-model``) when it has
    one, as `export` deploys it.
    `trust_run`: follow an import-path scenario that only the run's config.json names (`scenario_to_play`).
    `device`: where the networks play (cpu, cuda, auto as `TrainConfig.device`), whatever device trained the run.
    """
    on = resolve_device(device)
    run = load_run(run_dir, step, best=best, model_versions=model_versions, device=on)
    target = scenario_to_play(run, scenario, trust_run=trust_run)
    env = make_env(target, min(num_worlds, episodes), run.config.env_kwargs)
    learner = run.learner
    transfer = env.spec != run.spec
    if transfer:
        _check_transferable(run.config.layout, run.config.method, run.spec, env.spec, target)
        learner = Learner(env.spec, run.config, on)
        learner.agent.load_state_dict(run.learner.agent.state_dict())
        learner.agent.eval()
    first = run.config.eval_seed if seed is None else seed
    result = evaluate_learner(env, learner, [first + k for k in range(episodes)])
    return {
        **result.as_dict(),
        "run_dir": str(run.run_dir),
        "source_scenario": run.config.scenario,
        "scenario": target,
        "transfer": transfer,
        "step": run.step,
        "checkpoint": "best" if best else "step",
        "checkpoint_dir": str(run.checkpoint_dir),
        "method": run.config.method,
        "team": {t.name: t.n_agents for t in env.spec.types},
        "device": str(on),
    }


def _check_transferable(layout: str, method: str, source: TeamSpec, target: TeamSpec, scenario: str) -> None:
    if layout != "type":
        raise PolicyInterfaceError(
            f"method={method!r} has no per-type policies to copy onto the team of {scenario!r}; zero-shot transfer "
            "to another team needs an STSR run (--method stsr)"
        )
    for t in target.types:
        if t.name not in source.type_names:
            raise PolicyInterfaceError(
                f"scenario {scenario!r} has type {t.name!r}, which the run never trained (types {source.type_names!r})"
            )
        trained = source[t.name]
        if (trained.obs_size, trained.n_actions) != (t.obs_size, t.n_actions):
            raise PolicyInterfaceError(
                f"type {t.name!r}: trained with obs_size={trained.obs_size}, n_actions={trained.n_actions}, but "
                f"{scenario!r} has obs_size={t.obs_size}, n_actions={t.n_actions}; transfer needs equal sizes"
            )


def write_eval(result: dict[str, Any], out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    return out
