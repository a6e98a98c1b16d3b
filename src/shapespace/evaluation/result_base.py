"""The base of the evaluation's records (``evaluation.result``): what it adds to
``store.records.Record`` for metrics.json. A float may be NaN where there was nothing to
measure (the fields a record names in ``NAN``); a field without a default that is None is
written as null, one with a default is left out; a field whose JSON key is a Python keyword
(``with``, ``lambda``) is declared as ``with_`` and named in ``KEYS``.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields, replace
from typing import Any, ClassVar, TypeVar

from shapespace.store.records import Record, json_value

R = TypeVar("R", bound="Result")


@dataclass(frozen=True, kw_only=True)
class Result(Record):
    """A part of the evaluation's result (the module docstring says what it adds to Record)."""

    WHAT = "metrics"
    DAMAGED = "metrics"
    #: float fields that are NaN where nothing was measured (written and read as NaN)
    NAN: ClassVar[frozenset[str]] = frozenset()
    #: field name -> its JSON key, where the key is a Python keyword
    KEYS: ClassVar[dict[str, str]] = {}

    def to_dict(self) -> dict[str, Any]:
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            required = f.default is MISSING and f.default_factory is MISSING
            if f.name != "extra" and (v is not None or required):
                d[self.KEYS.get(f.name, f.name)] = json_value(v)
        return {**(getattr(self, "extra", None) or {}), **d}

    @classmethod
    def _build(cls: type[R], d: dict, path: str) -> R:
        names = {k: f for f, k in cls.KEYS.items()}
        d = {names.get(k, k): v for k, v in d.items()}
        nan = [k for k in cls.NAN if isinstance(d.get(k), float) and math.isnan(d[k])]
        try:
            r = super()._build({**d, **{k: 0.0 for k in nan}}, path)
        except TypeError as e:  # the field's JSON key in the message, not its Python name
            msg = e.args[0] if e.args else path
            for f, k in cls.KEYS.items():
                if msg == f"{path}.{f}" or msg.startswith((f"{path}.{f}.", f"{path}.{f}[")):
                    msg = f"{path}.{k}" + msg[len(f"{path}.{f}"):]
            raise TypeError(msg) from None
        return replace(r, **{k: math.nan for k in nan}) if nan else r

    def part(self, name: str) -> Any:
        """The field ``name`` (a method's row, by the method's name); KeyError if there is none."""
        if name not in {f.name for f in fields(self)}:
            raise KeyError(name)
        return getattr(self, name)


__all__ = ["Result"]
