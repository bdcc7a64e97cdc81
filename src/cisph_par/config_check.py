"""The checks every scene key goes through: a table whose keys must all be taken, typed
readers (numbers, strings, booleans, vectors) and value checks, each raising a one-line
:class:`~cisph_par.errors.InputError` that names the key."""
from __future__ import annotations

import math
import reprlib
from typing import Any, Callable

from .errors import InputError


class _Table:
    """A TOML table being consumed: every key must be taken, leftovers are unknown keys."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise InputError(f"{path}: must be a table, got {_tname(data)}")
        self.data, self.path, self.seen = data, path, set()

    def take(self, key: str, kind: Callable, default: Any = ..., check=None):
        name = f"{self.path}.{key}" if self.path else key
        self.seen.add(key)
        if key not in self.data:
            if default is ...:
                raise InputError(f"{name}: required key is missing")
            return default
        value = kind(self.data[key], name)
        if check is not None:
            problem = check(value)
            if problem:
                raise InputError(f"{name}: {problem}, got {_show(self.data[key])}")
        return value

    def done(self) -> None:
        extra = sorted(set(self.data) - self.seen)
        if extra:
            name = f"{self.path}.{extra[0]}" if self.path else extra[0]
            raise InputError(f"{name}: unknown key")


def _show(v: Any) -> str:
    """A value for a message: bounded in length and depth (reprlib), so a huge or deeply
    nested value cannot flood the line or recurse without end."""
    return reprlib.repr(v)


def _tname(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _float(v: Any, name: str, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{name}: must be a number, got {_tname(v)} {_show(v)}")
    if not math.isfinite(v) and not (allow_inf and v == math.inf):
        raise InputError(f"{name}: must be finite, got {_show(v)}")
    return float(v)


def _float_or_inf(v: Any, name: str) -> float:
    """A number where ``inf`` means "none" (a period of a constant, no time-step cap)."""
    return _float(v, name, allow_inf=True)


def _int(v: Any, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise InputError(f"{name}: must be an integer, got {_tname(v)} {_show(v)}")
    return v


def _str(v: Any, name: str) -> str:
    if not isinstance(v, str):
        raise InputError(f"{name}: must be a string, got {_tname(v)} {_show(v)}")
    return v


def _bool(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise InputError(f"{name}: must be true or false, got {_tname(v)} {_show(v)}")
    return v


def _vec(n: int, item=_float):
    def kind(v: Any, name: str) -> tuple:
        if not isinstance(v, list) or len(v) != n:
            raise InputError(f"{name}: must be an array of {n} values, got {_show(v)}")
        return tuple(item(x, f"{name}[{k}]") for k, x in enumerate(v))
    return kind


def _positive(v):
    return None if v > 0 else "must be > 0"


def _nonneg(v):
    return None if v >= 0 else "must be >= 0"


def _one_of(choices):
    return lambda v: None if v in choices else f"must be one of {', '.join(map(str, choices))}"


def _strings(v: Any, name: str) -> tuple:
    return tuple(_str(x, f"{name}[{k}]") for k, x in enumerate(
        v if isinstance(v, list) else _bad_list(name, v)))


def _known(choices):
    def check(v: tuple):
        bad = [x for x in v if x not in choices]
        if bad:
            return f"unknown {bad[0]!r}, must be among {', '.join(choices)}"
        return "must not repeat a name" if len(set(v)) != len(v) else None
    return check


def _bad_list(name: str, v: Any):
    raise InputError(f"{name}: must be an array of strings, got {_show(v)}")
