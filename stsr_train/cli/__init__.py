"""`python -m stsr_train`: one subcommand per module of this package, each a dataclass of arguments and a function.

    python -m stsr_train                                  # train STSR on the default scenario, evaluate, export
    python -m stsr_train train --scenario 3s5z --method qmix --budget-steps 200000 --seed 1
    python -m stsr_train train --scenario 2s3z --ablations no-re no-rd --learner.lr 5e-4
    python -m stsr_train eval RUN_DIR --scenario 4s5z_vs_4s6z   # zero-shot transfer by copying type policies
    python -m stsr_train plot RUN_DIR... --out curves.png
    python -m stsr_train represent RUN_DIR                    # paper Fig. 8

Every subcommand is one line of SUBCOMMANDS: name -> (module, help). The module defines ``COMMAND``, a
`Subcommand(args=<dataclass>, run=<function of it>)` (stsr_train/cli/_dataclass_args.py); it is imported only
when its subcommand runs, so `--help` of the whole CLI stays fast.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from typing import Any

from sim_node.errors import SimError
from stsr_ros.errors import StsrRosError
from stsr_train.errors import StsrTrainError

__all__ = ["SUBCOMMANDS", "main"]

# The subcommand registry. Add a subcommand with one line here and a module defining COMMAND.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("stsr_train.cli.train", "train a method (STSR, ablations, baselines) on a scenario"),
    "eval": ("stsr_train.cli.evaluate", "greedy evaluation of a run, or zero-shot transfer to another team"),
    "plot": ("stsr_train.cli.plot", "learning curves of one or more runs"),
    "represent": ("stsr_train.cli.represent", "paper Fig. 8: both representation branches in 2D"),
    "export": ("stsr_train.cli.export", "per-type ONNX policies and manifest for the robots"),
    "bag-report": ("stsr_train.cli.bag_report", "recorded ROS bags: per-episode results, action statistics"),
    "retrain-model": ("stsr_train.cli.retrain_model", "retrain the forward model from recorded bags"),
    "compare": ("stsr_train.cli.compare", "experiment grids: methods x scenarios x seeds, results page"),
}


def _command(module_name: str) -> Any:
    return importlib.import_module(module_name).COMMAND


def _usage() -> str:
    lines = [
        "usage: python -m stsr_train [SUBCOMMAND] [ARGS...]",
        "",
        "With no subcommand: train STSR on the default scenario with its preset, evaluate, export.",
        "",
        "subcommands:",
    ]
    width = max(len(n) for n in SUBCOMMANDS)
    lines += [f"  {name.ljust(width)}  {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", "`python -m stsr_train SUBCOMMAND --help` for its arguments."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if not args or (args[0] not in SUBCOMMANDS and args[0].startswith("-") and args[0] not in ("-h", "--help")):
            return int(_command("stsr_train.cli.default").main(args, "python -m stsr_train"))
        if args[0] in ("-h", "--help"):
            print(_usage())
            return 0
        if args[0] not in SUBCOMMANDS:
            print(f"error: unknown subcommand {args[0]!r}; choose one of {', '.join(SUBCOMMANDS)}", file=sys.stderr)
            return 2
        module_name, _ = SUBCOMMANDS[args[0]]
        return int(_command(module_name).main(args[1:], f"python -m stsr_train {args[0]}"))
    except (StsrTrainError, StsrRosError, SimError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "interrupted; `python -m stsr_train train` with the same --run-dir resumes from the last checkpoint",
            file=sys.stderr,
        )
        return 130
