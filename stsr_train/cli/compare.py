"""``python -m stsr_train compare``: experiment grids and campaigns, run by the lab (``lab/``, beside the packages).

The lab is the project's research tooling (grids, campaigns, results pages, artefacts committed to git): it lives in
the source checkout and is not installed with the wheel, and the product never imports it. This subcommand runs it as
a program, ``python -m lab compare ARGS`` from the checkout that holds this package, as the team launcher runs the
simulator; from an installed wheel it says where to get the lab instead.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from stsr_train.errors import StsrTrainError

__all__ = ["COMMAND", "LabNotFoundError", "checkout_root"]


class LabNotFoundError(StsrTrainError, FileNotFoundError):
    """``compare`` needs the lab, which only a source checkout holds."""


def checkout_root() -> Path:
    """The folder that holds ``stsr_train`` and, in a source checkout, ``lab``."""
    return Path(__file__).resolve().parents[2]


def run_lab(argv: Sequence[str]) -> int:
    root = checkout_root()
    if not (root / "lab" / "__main__.py").is_file():
        raise LabNotFoundError(
            f"`compare` runs the lab (experiment grids, campaigns, results pages), which is not part of the installed "
            f"package: {str(root / 'lab')!r} does not exist. Clone the repository and run the command in the clone"
        )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH", "")) if p)
    return subprocess.call([sys.executable, "-m", "lab", "compare", *argv], env=env)


class _Forward:
    """The registry's ``COMMAND`` interface (``main(argv, prog)``), forwarding every argument to the lab."""

    def main(self, argv: Sequence[str], prog: str) -> int:
        del prog  # the lab's own --help names the command as it is quoted everywhere: python -m stsr_train compare
        return run_lab(argv)


COMMAND = _Forward()
