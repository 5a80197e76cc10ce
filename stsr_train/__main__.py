"""`python -m stsr_train` (see stsr_train/cli.py)."""

from stsr_train.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
