"""``python -m stsr_train`` with no subcommand: train with the defaults (STSR on 2s3z, its preset), evaluate, export."""

from __future__ import annotations

from stsr_train.cli._dataclass_args import Subcommand
from stsr_train.cli.train import TrainArgs, preset_base, print_best
from stsr_train.config import TrainConfig

__all__ = ["COMMAND"]


def default_run(args: TrainArgs) -> int:
    from stsr_train.robots.export import export_run  # noqa: PLC0415 - torch only when the command runs (fast --help)
    from stsr_train.running.trainer import train  # noqa: PLC0415 - torch only when the command runs (fast --help)

    result = train(args.config.validate())
    final = result.final_eval
    print(f"run directory: {result.run_dir}")
    print(f"test win rate {final.win_rate:.3f}, return {final.mean_return:.2f} ({final.episodes} episodes)")
    print_best(result)
    print(f"learning curve: {result.run_dir / 'learning_curve.png'}")
    export = result.run_dir / "export"
    if result.already_finished and export.is_dir():
        print(f"already finished: nothing was trained; the exported policies stay as they were: {export}")
        return 0
    print(f"exported policies: {export_run(result.run_dir, export)}")
    return 0


COMMAND = Subcommand(
    args=TrainArgs,
    run=default_run,
    description=f"Train {TrainConfig().method} on {TrainConfig().scenario} with its preset, evaluate greedily, "
    "export the type policies for the robots. Takes the flags of `train`.",
    base=preset_base,
    flag_aliases={"ablations": ("--ablation",)},
)
