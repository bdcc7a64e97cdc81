"""Scene text: ``--set`` overrides (TOML literals, never evaluated) and writing a scene back to
TOML, so a run directory holds the scene exactly as it ran."""
from __future__ import annotations

import math
import tomllib
from typing import Any

from .errors import InputError


def _show(v: Any) -> str:
    import reprlib
    return reprlib.repr(v)


# ----------------------------------------------------------------------------- overrides
def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (``0.1``, ``true``, ``[0, 1]``, ``"a"``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise InputError(f"--set: value nested too deeply ({_show(text)})") from None


def apply_override(raw: dict, assignment: str) -> None:
    """Apply ``key.sub=value`` to a raw table in place; ``region.1.phase=gas`` indexes arrays."""
    if "=" not in assignment:
        raise InputError(f"--set {assignment}: must be key=value")
    key, text = assignment.split("=", 1)
    parts = [p for p in key.strip().split(".")]
    if not parts or any(not p for p in parts):
        raise InputError(f"--set {assignment}: bad key '{key}'")
    node: Any = raw
    for k, part in enumerate(parts[:-1]):
        name = ".".join(parts[:k + 1])
        if isinstance(node, list):
            if not part.isdecimal() or int(part) >= len(node):
                raise InputError(f"--set {key}: '{name}' is not an index of the array")
            node = node[int(part)]
        elif isinstance(node, dict):
            node = node.setdefault(part, {})
        else:
            raise InputError(f"--set {key}: '{'.'.join(parts[:k])}' is not a table")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdecimal() or int(last) >= len(node):
            raise InputError(f"--set {key}: '{last}' is not an index of the array")
        node[int(last)] = parse_value(text.strip())
    elif isinstance(node, dict):
        node[last] = parse_value(text.strip())
    else:
        raise InputError(f"--set {key}: '{'.'.join(parts[:-1])}' is not a table")


# ----------------------------------------------------------------------------- writing
_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"',
            "\\": "\\\\"}


def _toml_string(v: str) -> str:
    """A TOML basic string: quotes, backslashes and every control character escaped (TOML
    forbids U+0000..U+001F and U+007F unescaped), so ``tomllib.loads`` gives ``v`` back."""
    return '"' + "".join(_ESCAPES.get(c) or (f"\\u{ord(c):04X}" if ord(c) < 0x20 or c == "\x7f"
                                            else c) for c in v) + '"'


def _toml_key(k: Any) -> str:
    """A key bare when TOML allows it, else quoted (a key holding a dot or a space)."""
    k = str(k)
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) \
        else _toml_string(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return "inf" if v == math.inf else repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(raw: dict) -> str:
    """The raw scene table (after ``--set``) as TOML text, so a run directory holds the scene
    exactly as it ran; reading it back gives the same :class:`Config`."""
    lines: list = []
    for key, val in raw.items():
        if isinstance(val, dict):
            head = f"[{_toml_key(key)}]"
            lines.append(head if not any(isinstance(x, dict) for x in val.values()) else "")
            flat = {k: x for k, x in val.items() if not isinstance(x, dict)}
            if lines[-1] == "" and flat:
                lines[-1] = head
            lines += [f"{_toml_key(k)} = {_toml_value(x)}" for k, x in flat.items()]
            for k, x in val.items():
                if isinstance(x, dict):
                    lines.append(f"[{_toml_key(key)}.{_toml_key(k)}]")
                    lines += [f"{_toml_key(kk)} = {_toml_value(xx)}" for kk, xx in x.items()]
        elif isinstance(val, list) and val and all(isinstance(x, dict) for x in val):
            for item in val:
                lines.append(f"[[{_toml_key(key)}]]")
                lines += [f"{_toml_key(k)} = {_toml_value(x)}" for k, x in item.items()]
        else:
            lines.insert(0, f"{_toml_key(key)} = {_toml_value(val)}")
        lines.append("")
    return "\n".join(lines)
