"""`python -m stsr_train`: a typed CLI generated from the config dataclasses, and the subcommand registry.

    python -m stsr_train                                  # train STSR on the default scenario, evaluate, export
    python -m stsr_train train --scenario 3s5z --method qmix --budget-steps 200000 --seed 1
    python -m stsr_train train --scenario 2s3z --ablations no-re no-rd --learner.lr 5e-4
    python -m stsr_train eval RUN_DIR --scenario 4s5z_vs_4s6z   # zero-shot transfer by copying type policies
    python -m stsr_train plot RUN_DIR... --out curves.png
    python -m stsr_train represent RUN_DIR                    # paper Fig. 8

Every subcommand is one line of SUBCOMMANDS: name -> ("module:function", help), where function(argv) -> exit code.
Modules are imported only when their subcommand runs, so a subcommand whose module is not installed yet is listed
but reports that it is unavailable.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import itertools
import json
import sys
import textwrap
import typing
from collections.abc import Callable, Sequence
from typing import Any, Literal, get_args, get_origin

from stsr_train.config import PRESETS, TrainConfig, apply_preset, config_from_dict, config_to_dict
from stsr_train.errors import StsrTrainError

__all__ = ["DEFAULT_SCENARIO", "SUBCOMMANDS", "build_train_parser", "config_from_args", "main"]

DEFAULT_SCENARIO = "2s3z"

# The subcommand registry. Add a subcommand with one line here; its function takes the remaining argv.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("stsr_train.commands:train_main", "train a method (STSR, ablations, baselines) on a scenario"),
    "eval": ("stsr_train.commands:eval_main", "greedy evaluation of a run, or zero-shot transfer to another team"),
    "plot": ("stsr_train.commands:plot_main", "learning curves of one or more runs"),
    "represent": ("stsr_train.commands:represent_main", "paper Fig. 8: both representation branches in 2D"),
    "export": ("stsr_train.robots.export:main", "per-type ONNX policies and manifest for the robots"),
    "replay": ("stsr_train.robots.bag_report:main", "replay recorded ROS bags: per-episode results, action statistics"),
    "retrain-model": ("stsr_train.robots.retrain:main", "retrain the forward model from recorded bags"),
    "compare": ("stsr_train.experiments.compare:main", "experiment grids: methods x scenarios x seeds, results page"),
}


# ----- dataclass -> argparse -----
def _field_docs(cls: type[Any]) -> dict[str, str]:
    """Attribute docstrings (the string literal right after each field) of a dataclass."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, following in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(following, ast.Expr)
            and isinstance(following.value, ast.Constant)
            and isinstance(following.value.value, str)
        ):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def _add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type[Any], instance: Any, prefix: str) -> None:
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    group = parser.add_argument_group(prefix.rstrip(".") or "run") if prefix else parser
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        value = getattr(instance, f.name)
        if dataclasses.is_dataclass(hint):
            _add_dataclass_arguments(parser, hint, value, f"{prefix}{f.name}.")  # type: ignore[arg-type]
            continue
        dest = prefix + f.name
        flags = [f"--{prefix.replace('_', '-')}{f.name.replace('_', '-')}"]
        if dest == "ablations":
            flags.append("--ablation")
        help_text = f"{docs.get(f.name, '')} (default: {value!r})".replace("%", "%%")
        kwargs: dict[str, Any] = {"dest": dest, "default": argparse.SUPPRESS, "help": help_text}
        origin = get_origin(hint)
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif origin is Literal:
            kwargs["choices"] = get_args(hint)
        elif origin is dict:
            kwargs["type"] = _json_object
            kwargs["metavar"] = "JSON"
        elif origin is tuple:
            (item,) = {a for a in get_args(hint) if a is not Ellipsis}
            kwargs["nargs"] = "*"
            kwargs["choices"] = get_args(item) if get_origin(item) is Literal else None
        else:
            kwargs["type"] = hint
            kwargs["metavar"] = hint.__name__.upper()
        group.add_argument(*flags, **kwargs)


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({error})") from error
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} must be a JSON object")
    return value


def build_train_parser(prog: str = "python -m stsr_train train") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Train STSR, one of its ablations or a baseline. Flags override the scenario's preset, which "
        "overrides the defaults in stsr_train/config.py.",
    )
    parser.add_argument(
        "--preset",
        default=None,
        help=f"preset to apply before the flags: a scenario name with a preset ({', '.join(PRESETS)}) or 'none'; "
        "default: the scenario's own preset if it has one",
    )
    _add_dataclass_arguments(parser, TrainConfig, TrainConfig(), prefix="")
    return parser


def config_from_args(argv: Sequence[str], default_scenario: str = DEFAULT_SCENARIO) -> TrainConfig:
    """Defaults, then the preset, then the flags given; validated."""
    parser = build_train_parser()
    given = vars(parser.parse_args(list(argv)))
    preset = given.pop("preset")
    scenario = given.get("scenario", default_scenario)
    base = TrainConfig(scenario=scenario)
    if preset != "none":
        name = preset if preset is not None else scenario
        if preset is not None and name not in PRESETS:
            raise StsrTrainError(f"--preset {name!r} is not a preset; choose one of {', '.join(PRESETS)} or 'none'")
        base = apply_preset(base, name)
    data = config_to_dict(base)
    for dotted, value in given.items():
        node = data
        *parents, last = dotted.split(".")
        for part in parents:
            node = node[part]
        node[last] = list(value) if isinstance(value, list) else value
    return config_from_dict(data).validate()


# ----- dispatch -----
def _resolve(name: str) -> Callable[[list[str]], int]:
    target, _ = SUBCOMMANDS[name]
    module_name, _, function = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name:
            raise
        raise StsrTrainError(f"subcommand {name!r} needs module {module_name!r}, which is not installed yet") from error
    entry = getattr(module, function, None)
    if entry is None:
        raise StsrTrainError(f"subcommand {name!r}: module {module_name!r} has no entry point {function!r} yet")
    return typing.cast(Callable[[list[str]], int], entry)


def _usage() -> str:
    lines = ["usage: python -m stsr_train [SUBCOMMAND] [ARGS...]", "",
             "With no subcommand: train STSR on the default scenario with its preset, evaluate, export.", "",
             "subcommands:"]  # fmt: skip
    width = max(len(n) for n in SUBCOMMANDS)
    lines += [f"  {name.ljust(width)}  {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", "`python -m stsr_train SUBCOMMAND --help` for its arguments."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if not args:
            from stsr_train.commands import default_main

            return default_main([])
        if args[0] in ("-h", "--help"):
            print(_usage())
            return 0
        if args[0] not in SUBCOMMANDS:
            if args[0].startswith("-"):
                from stsr_train.commands import default_main

                return default_main(args)
            print(f"error: unknown subcommand {args[0]!r}; choose one of {', '.join(SUBCOMMANDS)}", file=sys.stderr)
            return 2
        return _resolve(args[0])(args[1:])
    except StsrTrainError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; `python -m stsr_train train` with the same --run-dir resumes from the last checkpoint",
              file=sys.stderr)  # fmt: skip
        return 130
