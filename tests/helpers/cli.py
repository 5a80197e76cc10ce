"""``python -m stsr_train ...`` run in the test's own process: the CLI's exit code, stdout and stderr without an
interpreter start and a torch import (~4 s of CPU) per call. Tests of what only a process shows (signals, the
``-m`` entry point, a killed run) start one instead."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass

import torch

from stsr_train.cli import main


@dataclass(frozen=True)
class CliResult:
    """What ``subprocess.run(..., capture_output=True, text=True)`` would hold."""

    returncode: int
    stdout: str
    stderr: str


def run_stsr_train(*args: str) -> CliResult:
    """``main(args)`` with stdout and stderr captured; an argparse exit is an exit code, as in a process. Torch's
    thread count, which ``train`` sets for its process, is put back for the tests that follow."""
    threads = torch.get_num_threads()
    out, err = io.StringIO(), io.StringIO()
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exit_:  # argparse's --help and usage errors; a message exits 1, as Python does
                if exit_.code is None or isinstance(exit_.code, int):
                    code = exit_.code or 0
                else:
                    print(exit_.code, file=err)
                    code = 1
    finally:
        torch.set_num_threads(threads)
    return CliResult(code, out.getvalue(), err.getvalue())
