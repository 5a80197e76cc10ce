"""``python -m lab compare ARGS``: the experiment grids and campaigns (lab/compare.py)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from lab.compare import COMMAND
from lab.errors import LabError
from stsr_train.errors import StsrTrainError

USAGE = "usage: python -m lab compare [ARGS...]   (`python -m lab compare --help` for the arguments)"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if args else 2
    if args[0] != "compare":
        print(f"error: unknown command {args[0]!r}; the lab has one: compare\n{USAGE}", file=sys.stderr)
        return 2
    try:
        return int(COMMAND.main(args[1:], "python -m stsr_train compare"))
    except (LabError, StsrTrainError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
