"""Plain data (a JSON object, a command line's values) into typed dataclasses: the one builder, and each field's rule.

A field's rule is its type (a ``Literal``'s values, int, float, bool, str, tuples and optionals of them) and, in its
metadata, a ``Rule`` (``field(default=1, metadata=rule(...))``). ``build_dataclass`` checks both for every value it
reads and names unknown and missing fields; ``field_errors`` checks a dataclass built in code (``validate``).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from stsr_train.errors import ConfigError

__all__ = ["FLATTEN", "Rule", "build_dataclass", "choice_error", "field_errors", "read_json", "rule", "type_error"]

D = TypeVar("D")


def read_json(path: Path, what: str, error: type[Exception] = ConfigError) -> Any:
    """The JSON document of a file the project wrote, or ``error`` naming the file and what is wrong with it
    (missing, unreadable, not UTF-8 JSON): the one reader of run-directory and config JSON files."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as missing:
        raise error(f"{what} {path} is missing; the run directory is incomplete") from missing
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as damaged:
        raise error(
            f"{what} {path} is damaged ({type(damaged).__name__}: {damaged}); the trainer writes it, so restore it "
            "from a copy of the run or train again"
        ) from damaged


FLATTEN: dict[str, bool] = {"flatten": True}
"""Field metadata of a nested dataclass whose fields are named without its own name in front (``seed``, not
``config.seed``): in messages here, and as flags (``stsr_train.cli``)."""


@dataclass(frozen=True)
class Rule:
    """A bound on a field's value: ``holds(value)``, else the error "<field>=<value> <says>"."""

    holds: Callable[[Any], bool]
    says: str


def rule(holds: Callable[[Any], bool], says: str) -> dict[str, Rule]:
    """Field metadata holding the rule: ``field(default=..., metadata=rule(lambda v: v >= 1, "must be ..."))``."""
    return {"rule": Rule(holds, says)}


def field_error(name: str, value: Any, hint: Any, metadata: Mapping[str, Any]) -> str | None:
    """Why ``value`` breaks the type ``hint`` or the metadata's ``Rule`` (a ``None`` of an optional field breaks no
    rule), or None."""
    error = type_error(name, value, hint)
    bound = metadata.get("rule")
    if error is None and bound is not None and value is not None and not bound.holds(value):
        error = f"{name}={value!r} {bound.says}"
    return error


def field_errors(instance: Any, prefix: str = "") -> list[str]:
    """Every field of the dataclass ``instance`` (and of its nested dataclasses) whose value breaks its type or its
    ``Rule``, in field order."""
    hints = typing.get_type_hints(type(instance))
    errors: list[str] = []
    for f in dataclasses.fields(instance):
        name, value, hint = prefix + f.name, getattr(instance, f.name), hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            errors += field_errors(value, f"{name}.")
            continue
        error = field_error(name, value, hint, f.metadata)
        if error is not None:
            errors.append(error)
    return errors


def type_error(name: str, value: Any, hint: Any) -> str | None:
    """Why ``value`` is not of the field type ``hint``, or None. Types other than those named in the module's
    docstring (a path, a list, a dict's contents) are left to the code that uses them."""
    origin = get_origin(hint)
    if origin is Literal:
        return choice_error(name, value, get_args(hint))
    if _is_union(hint):
        options = [option for option in get_args(hint) if option is not type(None)]
        if value is None and len(options) < len(get_args(hint)):
            return None
        errors = [type_error(name, value, option) for option in options]
        return None if None in errors else errors[0]
    if origin is tuple:
        (item, _) = get_args(hint)
        if not isinstance(value, tuple | list):
            items = {int: " of integers", float: " of numbers", str: " of strings"}.get(item, "")
            return f"{name}={value!r} must be a list{items}"
        return next((e for e in (type_error(name, element, item) for element in value) if e is not None), None)
    if origin is dict:
        return None if isinstance(value, dict) else f"{name}={value!r} must be a JSON object (a mapping)"
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return None if isinstance(value, hint) else f"{name}={value!r} must be a mapping of {hint.__name__} fields"
    wanted = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(hint)
    if wanted is None:
        return None
    if isinstance(value, bool) != (hint is bool) or not isinstance(value, (int, float) if hint is float else hint):
        return f"{name}={value!r} must be {wanted}"
    return None


def choice_error(name: str, value: object, allowed: tuple[str, ...]) -> str | None:
    if value not in allowed:
        return f"{name}={value!r} is not allowed; choose one of {', '.join(allowed)}"
    return None


def build_dataclass(
    cls: type[D],
    data: Mapping[str, Any],
    *,
    what: str = "field",
    prefix: str = "",
    derived: Mapping[str, Any] | None = None,
    from_text: Mapping[type, Callable[[str], Any]] | None = None,
    error: Callable[[str], Exception] = ConfigError,
) -> D:
    """A dataclass from a (possibly partial) nested mapping, each value checked against its field's type and rule.

    Nested dataclasses are built from mappings, lists become tuples where the field is a tuple, an integer becomes a
    float where the field is a float (JSON does not tell 1 from 1.0). An unknown key, a missing field (one without a
    default) and a value that breaks its field's rule are each an ``error(message)`` (default: ConfigError) naming
    the field (after ``prefix``), the value and the rule.

    ``derived``: fields the caller works out itself (a name from the key the object stands under); ``data`` may not
    hold them. ``from_text``: types that the data writes as strings, with the function that reads one.
    """
    reader = _Reader(what, from_text or {}, error)
    return reader.build(cls, data, prefix, derived or {})


@dataclass(frozen=True)
class _Reader:
    what: str
    from_text: Mapping[type, Callable[[str], Any]]
    error: Callable[[str], Exception]

    def build(self, cls: type[D], data: Mapping[str, Any], prefix: str, derived: Mapping[str, Any]) -> D:
        if not isinstance(data, Mapping):
            raise self.error(f"{data!r} must be a mapping of {cls.__name__} fields")
        hints = typing.get_type_hints(cls)
        fields = [f for f in dataclasses.fields(cls) if f.name not in derived]  # type: ignore[arg-type]
        unknown = sorted(set(data) - {f.name for f in fields})
        if unknown:
            known = ", ".join(sorted(f.name for f in fields))
            raise self.error(f"unknown {self.what} {prefix + unknown[0]!r}; known fields of {cls.__name__}: {known}")
        kwargs = dict(derived)
        for f in fields:
            name = prefix + f.name
            if f.name in data:
                inner = prefix if f.metadata.get("flatten") else f"{name}."
                value = self.read(name, data[f.name], hints[f.name], inner)
                problem = field_error(name, value, hints[f.name], f.metadata)
                if problem is not None:
                    raise self.error(problem)
                kwargs[f.name] = value
            elif _required(f):
                needed = ", ".join(g.name for g in fields if _required(g))
                raise self.error(f"missing {self.what} {name!r}; give it (a {cls.__name__} needs {needed})")
        return cls(**kwargs)

    def read(self, name: str, value: Any, hint: Any, inner: str) -> Any:
        """``value`` as the field type ``hint`` holds it (a nested dataclass built, its fields named after ``inner``;
        a list as a tuple); a value that cannot be read as one is returned as it is, for ``type_error`` to name."""
        options = [o for o in get_args(hint) if o is not type(None)] if _is_union(hint) else [hint]
        if value is None or len(options) != 1:
            return value
        (hint,) = options
        if hint in self.from_text:
            if not isinstance(value, str):
                raise self.error(f"{name}={value!r} must be a string naming a {hint.__name__}")
            return self.from_text[hint](value)
        if dataclasses.is_dataclass(hint) and isinstance(hint, type) and isinstance(value, Mapping):
            return self.build(hint, value, inner, {})
        if get_origin(hint) is tuple and isinstance(value, list):
            (item, _) = get_args(hint)
            return tuple(self.read(f"{name}[{i}]", element, item, f"{name}[{i}].") for i, element in enumerate(value))
        if hint is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        return value


def _is_union(hint: Any) -> bool:
    return get_origin(hint) in (typing.Union, types.UnionType)


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
