"""``python -m stsr_train eval``: greedy evaluation of a run, or zero-shot transfer to a larger team."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from stsr_train.cli._dataclass_args import Subcommand, positional
from stsr_train.config import EVAL_SEED, Device, file_name_part
from stsr_train.errors import StsrTrainError

__all__ = ["COMMAND", "EvalArgs"]


@dataclass
class EvalArgs:
    run_dir: Path = positional(required=True)
    """Run directory written by `train`."""
    scenario: str | None = None
    """Scenario to evaluate on; default: the run's own. A team with more units of the same types (4s5z_vs_4s6z for
    a 3s5z_vs_3s6z run) gets the type policies copied onto the new agents: zero-shot transfer."""
    episodes: int = 32
    """Greedy episodes."""
    seed: int = EVAL_SEED
    """Seed of the first episode (then seed+1, ...); the training evaluations' by default."""
    step: int | None = None
    """Checkpoint step; default: the latest."""
    best: bool = False
    """Play the checkpoint of the run's best greedy evaluation during training (checkpoints/best.json) instead of
    the latest. The training evaluations all used the same seeds, so give another --seed for an unbiased score."""
    out: Path | None = None
    """JSON file to write; default: RUN_DIR/eval_<scenario>.json."""
    trust_run: bool = False
    """Follow a 'package.module:factory' scenario that only the run's config.json names (importing it runs its
    code); without it such a run needs --scenario on the command line."""
    device: Device = "cpu"
    """Where the networks play: cpu, cuda, or auto = cuda if torch.cuda.is_available() else cpu. Any device reads
    any run: checkpoints hold CPU tensors."""


def evaluate_saved_run(args: EvalArgs) -> int:
    from stsr_train.running.evaluation import evaluate_run, write_eval  # noqa: PLC0415 - torch only when the command runs (fast --help)

    if args.episodes <= 0:
        raise StsrTrainError(f"--episodes={args.episodes!r} must be positive")
    result = evaluate_run(
        args.run_dir,
        scenario=args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        step=args.step,
        best=args.best,
        trust_run=args.trust_run,
        device=args.device,
    )
    out = args.out or args.run_dir / f"eval_{file_name_part(str(result['scenario']))}.json"
    write_eval(result, out)
    print(json.dumps(result, indent=1))
    print(f"written: {out}", file=sys.stderr)
    return 0


COMMAND = Subcommand(
    args=EvalArgs,
    run=evaluate_saved_run,
    description="Greedy evaluation of a trained run. With --scenario of a team with more units of the same types "
    "(e.g. 4s5z_vs_4s6z for a 3s5z_vs_3s6z run) the type policies are copied onto the new agents: zero-shot transfer.",
)
