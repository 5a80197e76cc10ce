"""Every subcommand follows one convention: a dataclass of arguments and a function of it (stsr_train/cli/)."""

from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from lab.compare import COMMAND as COMPARE
from stsr_train.cli import SUBCOMMANDS, main
from stsr_train.cli._dataclass_args import Subcommand
from stsr_train.cli.evaluate import COMMAND as EVAL
from stsr_train.cli.plot import COMMAND as PLOT


@pytest.mark.parametrize("name", [*(n for n in SUBCOMMANDS if n != "compare"), "lab compare", None])
def test_every_subcommand_is_a_dataclass_and_a_function_and_answers_help(
    name: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    # `compare` forwards to the lab (stsr_train/cli/compare.py), whose command follows the same convention
    module = {None: "stsr_train.cli.default", "lab compare": "lab.compare"}.get(name) or SUBCOMMANDS[str(name)][0]
    command = importlib.import_module(module).COMMAND
    assert isinstance(command, Subcommand)
    assert dataclasses.is_dataclass(command.args)
    with pytest.raises(SystemExit) as exit_info:
        command.main(["--help"], f"python -m stsr_train {name or ''}")
    assert exit_info.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_compare_runs_the_lab_as_a_program_from_the_checkout() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "stsr_train", "compare", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "usage: python -m stsr_train compare" in done.stdout
    assert "--commit-results" in done.stdout


def test_compare_without_the_lab_says_it_needs_a_checkout(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from stsr_train.cli import compare as forward

    monkeypatch.setattr(forward, "checkout_root", lambda: tmp_path)
    with pytest.raises(forward.LabNotFoundError, match=r"not part of the installed package: '.*/lab' does not exist"):
        forward.COMMAND.main(["--status"], "python -m stsr_train compare")


def test_the_cli_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in SUBCOMMANDS)


def test_positional_or_flag_and_required_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert EVAL.parse(["runs/a"]).run_dir == Path("runs/a")
    assert EVAL.parse(["--run-dir", "runs/b", "--episodes", "4"]).episodes == 4
    with pytest.raises(SystemExit):
        EVAL.parse([])
    assert "give RUN_DIR (or --run-dir)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        EVAL.parse(["runs/a", "--run-dir", "runs/b"])
    assert "given twice" in capsys.readouterr().err
    assert PLOT.parse(["a", "b", "--run-dir", "c"]).run_dirs == [Path("a"), Path("b"), Path("c")]


def test_repeated_list_flags_accumulate_and_the_invocation_is_kept() -> None:
    args = COMPARE.parse(["--grid", "a.json", "--grid", "b.json", "--no-run"])
    assert args.grid == [Path("a.json"), Path("b.json")]
    assert args.run is False
    assert args.invocation == ("--grid", "a.json", "--grid", "b.json", "--no-run")


def test_finish_by_is_for_campaigns_and_positive(capsys: pytest.CaptureFixture[str]) -> None:
    from lab.compare import compare

    args = COMPARE.parse(["--scenarios", "1s1z_vs_1z", "--methods", "qmix", "--finish-by-min", "30", "--dry-run"])
    assert compare(args) == 2
    assert "--finish-by-min applies to campaigns" in capsys.readouterr().err
    args = COMPARE.parse(["--grid", "experiments/campaigns/paper_2m/campaign.json", "--finish-by-min", "-5"])
    assert compare(args) == 2
    assert "--finish-by-min -5.0: give a positive number of minutes" in capsys.readouterr().err
    # with --status it prints what it would start, from the committed runs' speeds, and starts nothing
    args = COMPARE.parse(["--grid", "experiments/campaigns/paper_2m/campaign.json", "--status", "--finish-by-min", "1"])
    assert compare(args) == 0
    assert "--finish-by-min 1 on 2 workers would start 0 run(s):" in capsys.readouterr().out


def test_nested_flags_spell_their_prefix_with_dashes() -> None:
    from stsr_train.cli.train import config_from_args

    config = config_from_args(["--scenario", "1s1z_vs_1z", "--forward-model.pretrain-episodes", "8"])
    assert config.forward_model.pretrain_episodes == 8
