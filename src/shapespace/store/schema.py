"""Typed settings from JSON: a dataclass built from a dict with every key and value checked,
so a config file with a wrong field gives one line naming the field and what it should be.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import fields, is_dataclass
from typing import Any

from shapespace.errors import InputError


def _type_ok(value: object, tp: object) -> bool:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:  # JSON numbers, finite (Python's json reads NaN and Infinity)
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if tp is str:
        return isinstance(value, str)
    return True  # anything richer is checked by the dataclass itself


def _type_name(tp: object) -> str:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    return {int: "an integer", float: "a finite number", bool: "true or false", str: "a string",
            type(None): "null"}.get(tp, str(tp))  # type: ignore[call-overload]


def dataclass_from_dict(cls: type, d: object, source: str, where: str = "") -> Any:
    """``cls(**d)`` recursively, with every key and value checked against the dataclass."""
    if not isinstance(d, dict):
        raise InputError(source, f"{where or 'the config'} must be a JSON object, not {type(d).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise InputError(source, f"unknown setting {where + '.' if where else ''}{unknown[0]} "
                                 f"(known: {', '.join(names)})")
    kw = {}
    for name, value in d.items():
        f, tp, path = names[name], hints[name], f"{where}.{name}" if where else name
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if is_dataclass(default):
            kw[name] = dataclass_from_dict(type(default), value, source, path)
            continue
        if not _type_ok(value, tp):
            raise InputError(source, f"{path} must be {_type_name(tp)}, not {value!r}")
        kw[name] = float(value) if tp is float else value
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise InputError(source, f"{where or 'config'}: {e}") from None


__all__ = ["dataclass_from_dict"]
