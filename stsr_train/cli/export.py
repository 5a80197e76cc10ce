"""``python -m stsr_train export``: a run's type policies as ONNX graphs plus ``manifest.json``, for the robots."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from stsr_train.cli._dataclass_args import Subcommand, positional

__all__ = ["COMMAND", "ExportArgs"]


@dataclass
class ExportArgs:
    run_dir: Path = positional(required=True)
    """Run directory written by `python -m stsr_train train`."""
    out: Path | None = None
    """Export directory; default: RUN_DIR/export."""
    step: int | None = None
    """Checkpoint step; default: the latest model version, else the latest checkpoint."""
    best: bool = False
    """Export the checkpoint of the run's best greedy evaluation during training (checkpoints/best.json): for a run
    that ended below its best. The manifest's best_eval names that evaluation."""


def export(args: ExportArgs) -> int:
    from stsr_ros.export_manifest import ExportManifest  # noqa: PLC0415 - torch only when the command runs (fast --help)
    from stsr_train.robots.export import export_run  # noqa: PLC0415 - torch only when the command runs (fast --help)

    out = export_run(args.run_dir, args.out, step=args.step, best=args.best)
    manifest = ExportManifest.read(out)
    summary = {
        "export": str(out),
        "step": manifest.source_step,
        "model_version": manifest.source_model_version,
        "types": list(manifest.type_names),
    }
    if "best_eval" in manifest.extras:
        summary["best_eval"] = manifest.extras["best_eval"]
    print(json.dumps(summary))
    return 0


COMMAND = Subcommand(
    args=ExportArgs,
    run=export,
    description="Export a trained run's type policies for robots: one ONNX graph per agent type plus manifest.json.",
)
