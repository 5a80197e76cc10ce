"""``python -m stsr_train train``: train a method on a scenario (flags over the scenario's preset over the defaults)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from stsr_train.cli._dataclass_args import Subcommand, flatten
from stsr_train.config import PRESETS, TrainConfig, apply_preset
from stsr_train.errors import StsrTrainError
from stsr_train.running.collapse import COLLAPSE_HIGH, COLLAPSE_LOW

if TYPE_CHECKING:  # the CLI imports torch only when a command runs
    from stsr_train.running.trainer import TrainResult

__all__ = ["COMMAND", "TrainArgs", "config_from_args"]


@dataclass
class TrainArgs:
    """The trainer's configuration, and the preset the flags start from."""

    preset: str | None = None
    """Preset to apply before the flags: a scenario name with a preset, or 'none'; default: the scenario's own preset
    if it has one."""
    config: TrainConfig = flatten(default_factory=TrainConfig)


def preset_base(given: dict[str, Any]) -> TrainArgs:
    """The defaults, then the preset of ``--preset`` (or of the scenario); the flags given go on top of this."""
    preset = given.get("preset")
    scenario = given.get("scenario", TrainConfig().scenario)
    base = TrainConfig(scenario=scenario)
    if preset != "none":
        name = preset if preset is not None else scenario
        if preset is not None and name not in PRESETS:
            raise StsrTrainError(f"--preset {name!r} is not a preset; choose one of {', '.join(PRESETS)} or 'none'")
        base = apply_preset(base, name)
    return TrainArgs(preset=preset, config=base)


def train(args: TrainArgs) -> int:
    from stsr_train.running.trainer import train as run_training  # noqa: PLC0415 - torch only when the command runs (fast --help)

    result = run_training(args.config.validate())
    final = result.final_eval
    print(f"run directory: {result.run_dir}")
    if result.already_finished:
        print(
            f"already finished: trained {result.env_steps} env steps, budget_steps={args.config.budget_steps}; "
            "nothing was trained and no file was changed (a larger --budget-steps extends the run)"
        )
    print(
        f"final greedy evaluation at {result.env_steps} env steps: win rate {final.win_rate:.3f}, "
        f"return {final.mean_return:.2f} over {final.episodes} episodes (seeds {final.seeds[0]}..{final.seeds[-1]})"
    )
    print_best(result)
    return 0


def print_best(result: TrainResult) -> None:
    """Lines about the run's best evaluation (what `export --best` deploys) and, when it collapsed, a warning, so that
    nobody ships a collapsed last policy by accident."""
    best, final = result.best_eval, result.final_eval
    if best is not None and best.key() > (final.win_rate, final.mean_return):
        print(
            f"best greedy evaluation at {best.env_step} env steps: win rate {best.win_rate:.3f}, return "
            f"{best.mean_return:.2f}, above the final one on the same evaluation seeds (the best of many noisy "
            f"evaluations, so optimistic): `eval RUN --best --seed 2000000` scores it on unseen episodes; "
            f"`export --best` deploys it (checkpoints/best.json)"
        )
    elif best is not None:
        print(
            f"best greedy evaluation at {best.env_step} env steps: win rate {best.win_rate:.3f}, return "
            f"{best.mean_return:.2f}; the final one is not below it, so `export` (the latest) and `export --best` "
            "deploy policies that scored alike"
        )
    if result.collapse is not None:
        collapse = result.collapse
        print(
            f"WARNING: the run collapsed: test win rate {collapse.win_rate:.3f} at {collapse.env_step} env steps "
            f"after {collapse.high_win_rate:.3f} at {collapse.high_step} (below {100 * COLLAPSE_LOW:.0f} % after "
            f">= {100 * COLLAPSE_HIGH:.0f} %; eval.csv column `collapsed`); check the final evaluation before "
            "deploying the latest policy, or deploy the best one (`export --best`)"
        )


COMMAND = Subcommand(
    args=TrainArgs,
    run=train,
    description="Train STSR, one of its ablations or a baseline. Flags override the scenario's preset, which "
    "overrides the defaults in stsr_train/config.py.",
    base=preset_base,
    flag_aliases={"ablations": ("--ablation",)},
)


def config_from_args(
    argv: Sequence[str], values: Mapping[str, Any] | None = None, prog: str = "python -m stsr_train train"
) -> TrainConfig:
    """The validated configuration that ``train ARGV`` would run; ``values`` (dotted field names: ``seed``,
    ``learner.lr``) are set as data before the flags, as if given first (the scenario's preset applies to both)."""
    return COMMAND.parse(argv, prog, values).config.validate()
