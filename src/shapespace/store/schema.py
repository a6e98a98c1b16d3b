"""Settings declared once, and typed settings from JSON.

Each field of a settings dataclass carries its whole declaration in its metadata (``option``):
default, help, bounds or choices, its command-line name where it is not the generated one, and
whether it only says how a space is shown (``display``: no stage depends on it). Everything
that checks a setting reads that one declaration: the command line (``cli.options`` derives
its arguments and their help), JSON configs (``dataclass_from_dict``: one line naming the file
and the field), the dataclass itself (``check_fields``, from ``__post_init__``) and the
explorer's request checks (``space.options.check_option``). As scikit-learn's
``_parameter_constraints``: one declaration per parameter, several readers.

    elements: int = option(2400, lo=10, hi=MAX_ELEMENTS, flag="--elements", help="FEM elements over the space")
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import re
import types
import typing
from collections.abc import Iterator
from dataclasses import MISSING, dataclass, fields, is_dataclass
from typing import Any

from shapespace.errors import InputError

#: Bounds several settings share. Seeds: what numpy's and torch's generators take (numpy
#: refuses a negative or larger one). Iterations: the longest fits the paper runs are 4000
#: (its projection); 100 000 is hours at the fastest. Points of a surface sample or a decoded
#: subset: twice the paper's 2^15 (a Chamfer distance compares every point with every point).
MAX_SEED = 2**32 - 1
MAX_ITERATIONS = 100_000
MAX_POINTS = 1 << 16


@dataclass(frozen=True)
class Option:
    """One setting's declaration (kept in its field's metadata by ``option``).

    lo / hi: inclusive bounds (``above``: lo itself excluded); choices: the values allowed;
    flag: the command-line name where not generated from the field's path; display: how a
    space is shown, not what it is (no stage reads or hashes it); cli: offered on the command
    line."""

    help: str = ""
    lo: float | None = None
    hi: float | None = None
    above: bool = False
    choices: tuple = ()
    flag: str | None = None
    display: bool = False
    cli: bool = True

    def bounds_text(self) -> str:
        """The constraint in words: "from 10 to 200000", ">= 0", "one of nodal, mlp"; "" if none."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        lo, hi = _num(self.lo), _num(self.hi)
        if self.lo is not None and self.hi is not None:
            return f"above {lo} and at most {hi}" if self.above else f"from {lo} to {hi}"
        if self.lo is not None:
            return f"above {lo}" if self.above else f">= {lo}"
        return f"<= {hi}" if self.hi is not None else ""

    def problem(self, value: object) -> str | None:
        """What is wrong with a value of the right type ("must be from 10 to 200000"), or None."""
        if self.choices:
            return None if value in self.choices else f"must be {self.bounds_text()}"
        if self.lo is None and self.hi is None:
            return None
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return "must be a number"
        v = _as_float(value)
        ok = math.isfinite(v) and (self.lo is None or (v > self.lo if self.above else v >= self.lo)) \
            and (self.hi is None or v <= self.hi)
        return None if ok else f"must be {self.bounds_text()}"


def _as_float(value: numbers.Real) -> float:
    """``float(value)``; inf for an integer past float's range (10**400 from a JSON file)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


#: the largest integer a setting of ours takes, declared bounds or not (numpy's and torch's
#: integers are 64-bit: past it a value ends in an OverflowError far from where it was read)
MAX_INT = 2**63 - 1


def _num(x: float | None) -> str:
    if x is None:
        return ""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


def option(default: Any = MISSING, *, factory: Any = MISSING, help: str = "", lo: float | None = None,
           hi: float | None = None, above: bool = False, choices: tuple = (), flag: str | None = None,
           display: bool = False, cli: bool = True) -> Any:
    """A dataclass field with its declaration (see ``Option``)."""
    decl = Option(help, lo, hi, above, tuple(choices), flag, display, cli)
    return dataclasses.field(default=default, default_factory=factory, metadata={"option": decl})


def declaration(f: dataclasses.Field) -> Option:
    """A field's declaration (an empty one for a field declared without ``option``)."""
    return f.metadata.get("option", Option())


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@dataclass(frozen=True)
class Setting:
    """A leaf setting of a nested settings dataclass: its dotted path ("fem.elements"), the
    dataclass declaring it, its field, type, declaration and default."""

    path: str
    owner: type
    name: str
    type: Any
    decl: Option
    default: Any


def field_default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not MISSING else f.default


def settings(cls: type, prefix: str = "") -> Iterator[Setting]:
    """Every leaf setting of ``cls``, sub-configs (fields whose default is a dataclass) flattened
    into dotted paths, in declaration order."""
    hints = _hints(cls)
    for f in fields(cls):
        default = field_default(f)
        if is_dataclass(default):
            yield from settings(type(default), f"{prefix}{f.name}.")
        else:
            yield Setting(prefix + f.name, cls, f.name, hints[f.name], declaration(f), default)


def check_fields(obj: object) -> None:
    """Every declared constraint of a settings dataclass instance (from its ``__post_init__``):
    ValueError naming the setting ("Phi method must be one of nodal, mlp, not 'spline'")."""
    cls = type(obj)
    for f in fields(cls):
        value = getattr(obj, f.name)
        problem = None if value is None else declaration(f).problem(value)
        if problem:
            raise ValueError(f"{_label(cls, f.name)} {problem}, not {value!r}")


def _label(cls: type, name: str) -> str:
    """A setting as its messages name it: "Phi method", "FEM elements"."""
    return f"{cls.__name__.removesuffix('Config')} {name}"


def display_defaults(cls: type) -> dict[str, Any]:
    """The display fields of ``cls`` (``Option.display``) and their defaults."""
    return {f.name: field_default(f) for f in fields(cls) if declaration(f).display}


def identity(obj: Any) -> Any:
    """A settings dataclass with every display field (and its sub-configs') at its default:
    what defines the result, the part stages may read."""
    if not is_dataclass(obj):
        return obj
    subs = {f.name: identity(getattr(obj, f.name)) for f in fields(obj) if is_dataclass(getattr(obj, f.name))}
    return dataclasses.replace(obj, **display_defaults(type(obj)), **subs)


# -- values: from JSON and from command-line text ------------------------------------------------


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
    if tp is float:  # JSON numbers, finite (Python's json reads NaN and Infinity; 10**400 is an int)
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(_as_float(value))
    if tp is str:
        return isinstance(value, str)
    return True  # anything richer is checked by the dataclass itself


def _type_name(tp: object) -> str:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    return {int: "an integer", float: "a finite number", bool: "true or false", str: "a string",
            type(None): "null"}.get(tp, str(tp))  # type: ignore[call-overload]


def value_problem(tp: object, decl: Option, value: object) -> str | None:
    """What is wrong with ``value`` for a setting of type ``tp`` declared ``decl`` ("must be an
    integer", "must be from 10 to 200000"), or None."""
    if not _type_ok(value, tp):
        return f"must be {_type_name(tp)}"
    problem = None if value is None else decl.problem(value)
    if problem is None and isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_INT:
        return f"must be at most {MAX_INT} in magnitude"
    return problem


@functools.cache
def _table(cls: type) -> dict[str, Setting]:
    return {s.path: s for s in settings(cls)}


def declared_in(cls: type, name: str) -> Setting:
    """The declaration of the setting ``name`` (a dotted path: "fem.elements") of the settings
    dataclass ``cls``; KeyError naming what ``cls`` declares if it has none."""
    table = _table(cls)
    if name not in table:
        raise KeyError(f"{cls.__name__} declares no setting {name!r} (it has {', '.join(table)})")
    return table[name]


def check_setting(cls: type, name: str, value: object, where: str | None = None) -> Any:
    """``value`` if the declaration of ``name`` in ``cls`` allows it (ints as floats where the
    setting is a float), else an InputError naming ``where`` (default: ``name``) and what the
    value must be: ``steps: must be from 1 to 10000, not 0``. The one check of a value a user
    sent (a request's field, a parsed argument) against its declaration."""
    s = declared_in(cls, name)
    problem = value_problem(s.type, s.decl, value)
    if problem:
        shown = repr(value)
        raise InputError(where or name, f"{problem}, not {shown if len(shown) <= 40 else shown[:37] + '...'}")
    return float(value) if s.type is float and value is not None else value


def scalar_type(tp: object) -> type:
    """int, float, bool or str: the type of a setting's non-null values."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(tp) if a is not type(None))
    return tp  # type: ignore[return-value]


_INTEGER = re.compile(r"[+-]?[0-9]{1,30}")  # ASCII digits only: "²" or "٣" are not numbers here


def parse_text(tp: object, decl: Option, text: str) -> Any:
    """A command-line value for a setting of type ``tp``; ValueError("expected a whole number
    from 10 to 200000, got '5'") if it is not one the declaration allows."""
    kind, t = scalar_type(tp), text.strip()
    bounds = decl.bounds_text()
    if kind is int:
        want = "a whole number" + (f" {bounds}" if bounds else "")
        if not _INTEGER.fullmatch(t) or abs(int(t)) > MAX_INT or decl.problem(int(t)):
            raise ValueError(f"expected {want}, got {text!r}")
        return int(t)
    if kind is float:
        want = "a finite number" + (f" {bounds}" if bounds else "")
        try:
            v = float(t) if t.isascii() else math.nan
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or decl.problem(v):
            raise ValueError(f"expected {want}, got {text!r}")
        return v
    if decl.choices and t not in decl.choices:
        raise ValueError(f"expected {bounds}, got {text!r}")
    return t


def _shown_value(value: object) -> str:
    """A value as a message shows it: its repr, cut to 40 characters (10**400 has 401 digits)."""
    shown = repr(value)
    return shown if len(shown) <= 40 else shown[:37] + "..."


def dataclass_from_dict(cls: type, d: object, source: str, where: str = "") -> Any:
    """``cls(**d)`` recursively, with every key and value checked against the dataclass and its
    declarations; InputError naming ``source`` and the setting ("fem.elements must be ...")."""
    if not isinstance(d, dict):
        raise InputError(source, f"{where or 'the config'} must be a JSON object, not {type(d).__name__}")
    hints = _hints(cls)
    names = {f.name: f for f in fields(cls)}
    unknown = sorted(set(d) - set(names))
    if unknown:
        raise InputError(source, f"unknown setting {where + '.' if where else ''}{unknown[0]} "
                                 f"(known: {', '.join(names)})")
    kw = {}
    for name, value in d.items():
        f, tp, path = names[name], hints[name], f"{where}.{name}" if where else name
        default = field_default(f)
        if is_dataclass(default):
            kw[name] = dataclass_from_dict(type(default), value, source, path)
            continue
        problem = value_problem(tp, declaration(f), value)
        if problem and not _type_ok(value, tp):
            raise InputError(source, f"{path} {problem}, not {_shown_value(value)}")
        if problem:  # worded as the dataclass's own check words it
            raise InputError(source, f"{where + ': ' if where else ''}{_label(cls, name)} {problem}, "
                                     f"not {_shown_value(value)}")
        kw[name] = float(value) if tp is float else value
    try:
        return cls(**kw)
    except (TypeError, ValueError) as e:
        raise InputError(source, f"{where or 'config'}: {e}") from None


__all__ = ["MAX_ITERATIONS", "MAX_POINTS", "MAX_SEED", "Option", "Setting", "check_fields", "dataclass_from_dict", "declaration", "display_defaults",
           "field_default", "identity", "option", "parse_text", "scalar_type", "settings", "value_problem"]
