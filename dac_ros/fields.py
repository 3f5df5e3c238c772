"""The typed-field schema shared by the config dataclasses, the `dac-train` CLI and the ROS nodes.

A field's allowed values live on the field itself: its type annotation, and in its metadata a `Range`
(`ranged(...)`), a set of choices (`chosen(...)`) or a check function. One converter, `convert`, reads a
value as a field's type: strings are parsed (`dac-train --set lr=1e-3`, launcher `name:=value`), other
values are type-checked (ROS parameters, YAML, Python). `check_field` adds the field's range, and
`validate` runs both over a dataclass instance (the config classes call it in `__post_init__`), so a
value out of range is refused wherever it comes from, with the field, the value and the allowed range.

A number field without a range must be finite and >= 0 (`NONNEGATIVE`).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import numbers
import re
import types
import typing
from collections.abc import Callable
from dataclasses import field
from functools import cache
from typing import Any, NamedTuple


class Range(NamedTuple):
    """Allowed values low..high of a number field: [low, high], or (low, high] with low_open; high None:
    no upper bound. Floats must also be finite."""

    low: float
    high: float | None = None
    low_open: bool = False

    def __contains__(self, value: object) -> bool:
        v = typing.cast(float, value)
        if isinstance(v, float) and not math.isfinite(v):
            return False
        return (v > self.low if self.low_open else v >= self.low) and (self.high is None or v <= self.high)

    def __str__(self) -> str:
        return f"{'(' if self.low_open else '['}{self.low}, {'inf' if self.high is None else self.high}]"


NONNEGATIVE = Range(0)
"""The range of every int and float field that names none."""


def ranged(default: Any, low: float, high: float | None = None, *, low_open: bool = False, **meta: Any) -> Any:
    """A dataclass field with `default` whose value must lie in Range(low, high, low_open)."""
    return field(default=default, metadata={"range": Range(low, high, low_open), **meta})


def chosen(default: str, choices: tuple[str, ...], **meta: Any) -> Any:
    """A dataclass field with `default` whose value must be one of `choices`."""
    assert default in choices, (default, choices)
    return field(default=default, metadata={"choices": choices, **meta})


def checked(default: Any, check: Callable[[Any], None], **meta: Any) -> Any:
    """A dataclass field with `default` whose value `check` accepts (it raises ValueError with the reason)."""
    return field(default=default, metadata={"check": check, **meta})


# ---- the converter -------------------------------------------------------------------------------------
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _optional(annotation: Any) -> tuple[Any, bool]:
    """(X, True) for `X | None`, (annotation, False) otherwise."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(annotation)) == 2:
            return args[0], True
    return annotation, False


def _type_name(annotation: Any) -> str:
    return annotation.__name__ if isinstance(annotation, type) else str(annotation)


def convert(value: Any, annotation: Any) -> Any:
    """`value` as the type `annotation` names (bool, int, float, str, tuple[int, ...], dict, or X | None).

    A string for a non-string type is parsed: bools from 1/true/yes/on and 0/false/no/off, tuples from
    "64,64", "[64, 64]" or "(64, 64)", and "" or "none" for None. Any other value is type-checked: an int is
    not a bool, an int is a valid float (returned as float), a list of ints a valid tuple. Layer-size
    tuples must be non-empty and positive. ValueError with the reason (naming the value) otherwise."""
    inner, optional = _optional(annotation)
    if optional:
        if value is None or (isinstance(value, str) and value.strip().lower() in ("", "none", "null")):
            return None
        return convert(value, inner)
    if inner is str:
        if not isinstance(value, str):
            raise ValueError(f"{value!r} is not a string")
        return value
    if isinstance(value, str):
        return _parse(value, inner)
    if inner is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{value!r} is not a bool")
        return value
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{value!r} is not an integer")
        return int(value)
    if inner is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{value!r} is not a number")
        return float(value)
    if typing.get_origin(inner) is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{value!r} is not a list of integers")
        items = list(value)
        if not items or any(isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1 for v in items):
            raise ValueError(f"{items!r} is not a non-empty list of positive integers")
        return tuple(int(v) for v in items)
    if inner is dict or typing.get_origin(inner) is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{value!r} is not a mapping")
        return dict(value)
    raise TypeError(f"convert: unsupported field type {annotation!r}")


def _parse(text: str, annotation: Any) -> Any:
    s, unreadable = text.strip(), ValueError(f"cannot read {text!r} as {_type_name(annotation)}")
    if annotation is bool and s.lower() in _TRUE + _FALSE:
        return s.lower() in _TRUE
    if typing.get_origin(annotation) is tuple:
        try:
            items = [int(x) for x in s.strip("()[] ").split(",") if x.strip()]
        except ValueError:
            raise unreadable from None
        return convert(items, annotation)
    try:
        if annotation is int:
            return int(s)
        if annotation is float:
            return float(s)
    except ValueError:
        pass
    raise unreadable


# ---- ranges, choices, checks -------------------------------------------------------------------------------
def check_value(value: Any, annotation: Any, metadata: typing.Mapping[str, Any]) -> Any:
    """`value` converted to `annotation` and checked against the field `metadata` (range, choices, check);
    numbers without a range must be finite and >= 0. ValueError with the reason otherwise."""
    value = convert(value, annotation)
    if value is None:
        return value
    if isinstance(value, int | float) and not isinstance(value, bool):
        bounds = metadata.get("range", NONNEGATIVE)
        if value not in bounds:
            raise ValueError(f"{value} is out of range {bounds}")
    if "choices" in metadata and value not in metadata["choices"]:
        raise ValueError(f"{value!r} is not one of {', '.join(metadata['choices'])}")
    if "check" in metadata:
        metadata["check"](value)
    return value


def field_types(cls: type) -> dict[str, Any]:
    """name -> resolved type annotation of every field of the dataclass `cls`."""
    return _field_types(cls)


@cache
def _field_types(cls: type) -> dict[str, Any]:  # (as `type`: mypy takes a dataclass's type[...] for unhashable)
    return typing.get_type_hints(cls)


def field_spec(cls: type, name: str) -> dataclasses.Field:
    """The dataclass field `name` of `cls`; ValueError naming the fields otherwise."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f
    names = sorted(f.name for f in dataclasses.fields(cls))
    raise ValueError(f"{cls.__name__} has no field {name!r}; fields: {names}")


def check_field(cls: type, name: str, value: Any) -> Any:
    """`value` converted and checked as field `name` of `cls`; ValueError '<Class>.<name>: <reason>'."""
    f = field_spec(cls, name)
    try:
        return check_value(value, field_types(cls)[name], f.metadata)
    except ValueError as e:
        raise ValueError(f"{cls.__name__}.{name}: {e}") from None


def validate(obj: Any) -> None:
    """Convert and check every field of the dataclass instance `obj` in place (call from __post_init__)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        new = check_field(type(obj), f.name, value)
        if new is not value:
            object.__setattr__(obj, f.name, new)


def field_docs(cls: type) -> dict[str, str]:
    """The first line of the docstring under each dataclass field of `cls` and its bases."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            class_def = ast.parse(inspect.getsource(klass)).body[0]
        except (OSError, TypeError, IndexError):
            continue
        if not isinstance(class_def, ast.ClassDef):
            continue
        body = class_def.body
        for prev, node in zip(body, body[1:]):
            if (
                isinstance(prev, ast.AnnAssign)
                and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr)
                and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)
            ):
                docs[prev.target.id] = node.value.value.strip().splitlines()[0]
    return docs


def split_assignment(item: str) -> tuple[str, str]:
    """('lr', '1e-3') from 'lr=1e-3'; ValueError naming the item otherwise."""
    if "=" not in item:
        raise ValueError(f"override {item!r}: expected FIELD=VALUE")
    k, v = item.split("=", 1)
    return k.strip(), v.strip()


def parse_seeds(text: str) -> list[int]:
    """The --seeds of dac-train and dac-study: '0-4' -> [0, 1, 2, 3, 4]; '0,2,5' -> [0, 2, 5] (ranges may be
    mixed in: '0-2,7'). ValueError naming the text otherwise (empty, negative, a reversed range, a seed twice)."""
    seeds: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ValueError(f"--seeds {text!r}: {part!r} is not a seed or a range A-B")
        a, b = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if b < a:
            raise ValueError(f"--seeds {text!r}: range {a}-{b} is reversed")
        seeds.extend(range(a, b + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r}: a seed appears twice")
    return seeds
