"""The one way a subcommand is declared: a dataclass of its arguments and a function of that dataclass.

A field becomes ``--field-name`` (nested dataclasses ``--parent.field-name``), its attribute docstring the help text,
its default the default shown. Field metadata adjusts a field:

- ``positional(required=...)``: also accepted as a positional argument (``RUN_DIR`` and ``--run-dir`` both work);
- ``flatten()``: a nested dataclass whose fields take no ``parent.`` prefix (train's ``TrainConfig``);
- ``aliases("--ablation")``: more spellings of the flag;
- ``invocation()``: not a flag; filled with the arguments this command was called with (compare records them).

`Subcommand.main(argv)` parses, builds the dataclass (defaults, then `base` if given, then the flags given), calls
`run` and returns its exit code. Parsing is tested by calling `main([...])` or `parse([...])` directly.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import itertools
import json
import textwrap
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar, get_args, get_origin

from stsr_train.config import set_dotted
from stsr_train.typed_data import FLATTEN, build_dataclass

__all__ = ["Subcommand", "aliases", "field_docs", "flatten", "invocation", "positional"]

A = TypeVar("A")


def positional(*, required: bool = False, **kwargs: Any) -> Any:
    """A field that is also a positional argument; a required one has no default and must be given one way."""
    if required:
        kwargs["default"] = None
    return dataclasses.field(metadata={"positional": True, "required": required}, **kwargs)


def flatten(**kwargs: Any) -> Any:
    """A nested dataclass field whose own fields are flags without a prefix."""
    return dataclasses.field(metadata=FLATTEN, **kwargs)


def aliases(*flags: str, **kwargs: Any) -> Any:
    """A field with extra flag spellings."""
    return dataclasses.field(metadata={"aliases": flags}, **kwargs)


def invocation() -> Any:
    """A field holding the command's own arguments (not a flag)."""
    return dataclasses.field(default=(), metadata={"invocation": True})


def field_docs(cls: type[Any]) -> dict[str, str]:
    """Attribute docstrings (the string literal right after each field) of a dataclass."""
    return dict(_field_docs(cls))  # type: ignore[arg-type]  # classes hash by identity; mypy cannot tell type[Any]


@functools.cache
def _field_docs(cls: type[Any]) -> dict[str, str]:
    # Parsed once per class: a grid builds one configuration per run through the trainer's parser.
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


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({error})") from error
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} must be a JSON object")
    return value


def _without_none(hint: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True); anything else -> (hint, False)."""
    if get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(get_args(hint)) == 2:
            return args[0], True
    return hint, False


def _argument_kwargs(hint: Any) -> dict[str, Any]:
    hint, _ = _without_none(hint)
    origin = get_origin(hint)
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is Literal:
        return {"choices": get_args(hint)}
    if origin is dict:
        return {"type": _json_object, "metavar": "JSON"}
    if origin in (tuple, list, Sequence, typing.Sequence) or (
        inspect.isclass(origin) and issubclass(origin, Sequence) and origin is not str
    ):
        (item,) = {a for a in get_args(hint) if a is not Ellipsis}
        if get_origin(item) is Literal:
            return {"nargs": "*", "action": "extend", "choices": get_args(item)}
        return {"nargs": "*", "action": "extend", "type": item, "metavar": item.__name__.upper()}
    return {"type": hint, "metavar": getattr(hint, "__name__", "VALUE").upper()}


def _is_list(kwargs: dict[str, Any]) -> bool:
    return kwargs.get("nargs") == "*"


@dataclass(frozen=True)
class Subcommand(Generic[A]):
    """A subcommand: its arguments' dataclass, the function that runs it, and how to describe it."""

    args: type[A]
    run: Callable[[A], int]
    description: str
    base: Callable[[dict[str, Any]], A] | None = None
    """Builds the arguments the flags start from, given the flags' values (train: the scenario's preset)."""
    flag_aliases: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """More spellings of a flag, by field name (for fields of dataclasses declared elsewhere)."""

    def parser(self, prog: str) -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog=prog, description=self.description)
        self._add(parser, self.args, _defaults(self.args), prefix="")
        return parser

    def _add(self, parser: argparse.ArgumentParser, cls: type[Any], defaults: dict[str, Any], prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        docs = field_docs(cls)
        group: Any = parser.add_argument_group(prefix.rstrip(".")) if prefix else parser
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            if f.metadata.get("invocation"):
                continue
            value = defaults[f.name]
            if dataclasses.is_dataclass(hint):
                nested = "" if f.metadata.get("flatten") else f"{prefix}{f.name}."
                self._add(parser, hint, value, nested)  # type: ignore[arg-type]
                continue
            dest = prefix + f.name
            shown = "required" if _required(f) else f"default: {value!r}"
            if isinstance(value, Path):
                shown = f"default: {str(value)!r}"
            help_text = f"{docs.get(f.name, '')} ({shown})".replace("%", "%%")
            kwargs = _argument_kwargs(hint)
            flags = [f"--{prefix.replace('_', '-')}{f.name.replace('_', '-')}", *f.metadata.get("aliases", ())]
            flags += self.flag_aliases.get(dest, ())
            if f.metadata.get("positional"):
                metavar = f.name.upper().rstrip("S") if _is_list(kwargs) else f.name.upper()
                positional_kwargs = {k: v for k, v in kwargs.items() if k != "metavar"}
                positional_kwargs.setdefault("nargs", "?")
                group.add_argument(
                    f"{dest}.positional", metavar=metavar, default=None, help=help_text, **positional_kwargs
                )
                help_text = f"the same as {metavar}, as a flag"
            group.add_argument(*flags, dest=dest, default=argparse.SUPPRESS, help=help_text, **kwargs)

    def parse(self, argv: Sequence[str], prog: str = "", values: Mapping[str, Any] | None = None) -> A:
        """The arguments: defaults (or `base`), then ``values`` (by dotted field name, as a program passes them),
        then the flags given. argparse errors exit 2 with the usage."""
        parser = self.parser(prog or "python -m stsr_train")
        given = {**(values or {}), **vars(parser.parse_args(list(argv)))}
        for key in [k for k in given if k.endswith(".positional")]:
            value = given.pop(key)
            name = key.removesuffix(".positional")
            if value in (None, []):
                continue
            if name in given and isinstance(value, list):
                given[name] = [*value, *given[name]]
            elif name in given:
                parser.error(f"{name.replace('_', '-')} given twice ({value!r} and {given[name]!r}); give it once")
            else:
                given[name] = value
        data = _as_dict(self.base(given)) if self.base is not None else _defaults(self.args)
        for dotted, value in given.items():
            set_dotted(data, _dataclass_path(self.args, dotted), value)
        for f in dataclasses.fields(self.args):  # type: ignore[arg-type]
            if f.metadata.get("invocation"):
                data[f.name] = tuple(argv)
        result = build_dataclass(self.args, data)
        for f in dataclasses.fields(self.args):  # type: ignore[arg-type]
            if _required(f) and getattr(result, f.name) in (None, (), []):
                parser.error(f"give {f.name.upper()} (or --{f.name.replace('_', '-')})")
        return result

    def main(self, argv: Sequence[str], prog: str) -> int:
        return self.run(self.parse(argv, prog))


def _required(f: dataclasses.Field[Any]) -> bool:
    no_default = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    return bool(f.metadata.get("required")) or no_default


def _defaults(cls: type[Any]) -> dict[str, Any]:
    """Every field's default as a nested dict; None for a field the user must give."""
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            values[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
            values[f.name] = _as_dict(value) if dataclasses.is_dataclass(value) else value
        else:
            values[f.name] = None
    return values


def _dataclass_path(cls: type[Any], dotted: str) -> list[str]:
    """A flag's dest -> the path of keys in the nested dict, through flattened fields."""
    hints = typing.get_type_hints(cls)
    head, _, rest = dotted.partition(".")
    names = {f.name: f for f in dataclasses.fields(cls)}
    if head in names and not rest:
        return [head]
    if head in names and rest:
        return [head, *_dataclass_path(hints[head], rest)]
    for f in dataclasses.fields(cls):
        if f.metadata.get("flatten"):
            try:
                return [f.name, *_dataclass_path(hints[f.name], dotted)]
            except KeyError:
                continue
    raise KeyError(dotted)


def _as_dict(instance: Any) -> dict[str, Any]:
    return {
        f.name: _as_dict(v) if dataclasses.is_dataclass(v := getattr(instance, f.name)) else v
        for f in dataclasses.fields(instance)
    }
