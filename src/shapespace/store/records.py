"""Typed JSON records: a frozen dataclass whose stored form is checked once, where it is read.

A :class:`Record` subclass declares its fields with types from a small vocabulary (bool, int,
float, str, ``dict``, ``list``, another Record, ``tuple[X, ...]`` of them, ``dict[str, X]``,
``X | None``); ``to_dict`` writes the JSON form (None fields left out, tuples as lists) and
``from_dict`` reads it back, checking every field against its type and raising an InputError at
``where`` that names the first one wrong. Fields with a default may be missing (a record written
by an older version); keys the record does not declare are refused (a damaged or foreign file),
unless it declares ``extra: dict[str, Any] | None``, which keeps them as they were and writes
them back (what another version of a summary said beside today's fields).
Stage summaries (``space.storage.summary``), ``Space.info`` and the evaluation's result are
Records, so no layer reads them by string key.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import MISSING, fields
from typing import Any, ClassVar, TypeVar

from shapespace.errors import InputError

R = TypeVar("R", bound="Record")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check(tp: Any, v: object, path: str) -> Any:
    """``v`` converted to the Python value of type ``tp`` (nested records built, lists as
    tuples where declared), or a TypeError naming ``path``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        for a in kinds[:-1]:
            try:
                return _check(a, v, path)
            except TypeError:
                pass
        return _check(kinds[-1], v, path)  # its error names the innermost field that is wrong
    if tp is Any:
        return v
    if isinstance(tp, type) and issubclass(tp, Record):
        if not isinstance(v, dict):
            raise TypeError(path)
        return tp._build(v, path)
    if tp is bool:
        if not isinstance(v, bool):
            raise TypeError(path)
        return v
    if tp is int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise TypeError(path)
        return v
    if tp is float:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v):
            raise TypeError(path)  # NaN refused; an infinite energy is a value
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise TypeError(path)
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise TypeError(path)
        return tuple(_check(args[0], x, f"{path}[{i}]") for i, x in enumerate(v))
    if origin is dict or tp is dict:
        if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
            raise TypeError(path)
        return {k: _check(args[1], x, f"{path}.{k}") for k, x in v.items()} if args else v
    if origin is list or tp is list:
        if not isinstance(v, (list, tuple)):
            raise TypeError(path)
        return [_check(args[0], x, f"{path}[{i}]") for i, x in enumerate(v)] if args else list(v)
    raise TypeError(f"{path} (undeclarable type {tp!r})")


def json_value(v: Any) -> Any:
    """``v`` as JSON: records (anything with ``to_dict``) as their dicts, tuples as lists."""
    if hasattr(v, "to_dict"):  # a Record, or another typed record with its own JSON form
        return v.to_dict()
    if isinstance(v, (tuple, list)):
        return [json_value(x) for x in v]
    if isinstance(v, dict):
        return {k: json_value(x) for k, x in v.items()}
    return v


@dataclasses.dataclass(frozen=True)
class Record:
    """Base of the typed records (see the module docstring)."""

    #: what the record is, in error messages ("projection summary")
    WHAT: ClassVar[str] = "record"
    #: the file kind a damaged record is reported as ("damaged manifest (...)")
    DAMAGED: ClassVar[str] = "manifest"

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: json_value(getattr(self, f.name)) for f in fields(self)
             if getattr(self, f.name) is not None and f.name != "extra"}
        return {**(getattr(self, "extra", None) or {}), **d}

    @classmethod
    def from_dict(cls: type[R], d: object, where: object) -> R:
        """The record stored as ``d``; InputError at ``where`` naming the field that is wrong."""
        if not isinstance(d, dict):
            raise InputError(where, f"damaged {cls.DAMAGED} ({cls.WHAT} is not an object)")
        try:
            return cls._build(d, cls.WHAT)
        except TypeError as e:
            raise InputError(where, f"damaged {cls.DAMAGED} ({e.args[0] if e.args else cls.WHAT} is missing or of "
                                    "the wrong type)") from None

    @classmethod
    def _build(cls: type[R], d: dict, path: str) -> R:
        hints, kw = _hints(cls), {}
        known = {f.name for f in fields(cls)} - {"extra"}
        extra = sorted(set(d) - known)
        if extra and "extra" not in _hints(cls):
            raise TypeError(f"{path}.{extra[0]}")
        if extra:  # a record declaring ``extra`` keeps what another version wrote beside its fields
            kw["extra"] = {k: d[k] for k in extra}
        for f in fields(cls):
            if f.name == "extra":
                continue
            if f.name not in d:
                if f.default is MISSING and f.default_factory is MISSING:
                    raise TypeError(f"{path}.{f.name}")
                continue
            kw[f.name] = _check(hints[f.name], d[f.name], f"{path}.{f.name}")
        return cls(**kw)


__all__ = ["Record", "json_value"]
