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


def export(args: ExportArgs) -> int:
    from stsr_ros.export_manifest import ExportManifest
    from stsr_train.robots.export import export_run

    out = export_run(args.run_dir, args.out, step=args.step)
    manifest = ExportManifest.read(out)
    summary = {
        "export": str(out),
        "step": manifest.source_step,
        "model_version": manifest.source_model_version,
        "types": list(manifest.type_names),
    }
    print(json.dumps(summary))
    return 0


COMMAND = Subcommand(
    args=ExportArgs,
    run=export,
    description="Export a trained run's type policies for robots: one ONNX graph per agent type plus manifest.json.",
)
