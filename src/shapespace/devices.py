"""The one check of a torch device name, for command-line flags and settings files alike.

``device_problem`` says what is wrong with a name's spelling (any machine: a config file is
checked where it is read, whatever machine made it); ``resolve_device`` also checks that the
device exists on this machine and turns "auto" into CUDA where there is one, else the CPU.
"""

from __future__ import annotations

import torch

from shapespace.errors import InputError

#: what a device setting may be, in words
DEVICES = "cpu, cuda, cuda:N or auto"


def device_problem(name: object) -> str | None:
    """What is wrong with ``name`` as a device name ("unknown device 'tpu' (expected ...)"), or None."""
    if not isinstance(name, str):
        return f"must be a device name ({DEVICES}), not {type(name).__name__}"
    if name in ("cpu", "cuda", "auto"):
        return None
    idx = name[5:] if name.startswith("cuda:") else ""
    if idx.isascii() and idx.isdigit() and len(idx) <= 4:
        return None
    shown = repr(name) if len(name) <= 40 else repr(name[:37] + "...")
    return f"unknown device {shown} (expected {DEVICES})"


def resolve_device(name: str | None, source: str = "--device") -> str:
    """A torch device name that exists on this machine ("auto": CUDA if present, else CPU;
    None: the CPU); InputError naming ``source`` (the flag, or the file and its field) if
    ``name`` is misspelt or names a device this machine lacks."""
    if name is None:
        return "cpu"
    problem = device_problem(name)
    if problem:
        raise InputError(source, problem)
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return name
    if not torch.cuda.is_available():
        raise InputError(source, f"{name}: CUDA is not available on this machine (use cpu or auto)")
    if ":" in name and int(name[5:]) >= torch.cuda.device_count():
        raise InputError(source, f"no CUDA device {name[5:]} (this machine has {torch.cuda.device_count()})")
    return name


def usable_device(name: str) -> str:
    """``name`` if it exists on this machine, else "cpu": where a space made on another machine
    (its flow stored "cuda:1", say) shows its deformations here."""
    try:
        return resolve_device(name)
    except InputError:
        return "cpu"


__all__ = ["DEVICES", "device_problem", "resolve_device", "usable_device"]
