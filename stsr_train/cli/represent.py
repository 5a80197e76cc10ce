"""``python -m stsr_train represent``: paper Fig. 8 for an STSR run."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from stsr_train.cli._dataclass_args import Subcommand, positional

__all__ = ["COMMAND", "RepresentArgs"]


@dataclass
class RepresentArgs:
    run_dir: Path = positional(required=True)
    """Run directory written by `train`."""
    out: Path | None = None
    """Output directory; default: RUN_DIR/represent."""
    episodes: int = 8
    """Greedy episodes to read representations from."""
    step: int | None = None
    """Checkpoint step; default: the latest."""
    trust_run: bool = False
    """Follow a 'package.module:factory' scenario that only the run's config.json names (importing it runs its
    code); without it such a run needs --scenario on the command line."""


def represent(args: RepresentArgs) -> int:
    from stsr_train.running.represent import represent_run  # noqa: PLC0415 - torch only when the command runs (fast --help)

    out = args.out or args.run_dir / "represent"
    report = represent_run(args.run_dir, out, episodes=args.episodes, step=args.step, trust_run=args.trust_run)
    print(json.dumps(report.__dict__, indent=1))
    return 0


COMMAND = Subcommand(
    args=RepresentArgs,
    run=represent,
    description="Paper Fig. 8: the RL and predictor branches of the common representation of an STSR run, projected "
    "to 2D by PCA and coloured by type, with silhouette scores of the type separation.",
)
