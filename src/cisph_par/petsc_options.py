"""PETSc start-up and the options database: the command line beats the scene's defaults.

PETSc is initialised once per process, with the PETSc part of the command line, so options
such as ``-log_view`` (read only at start-up) work. Scene defaults go into the same options
database through :func:`set_default`, which never overrides an option the user gave; the
objects then read everything in one ``setFromOptions``.

Nothing here imports PETSc at module import time: ``import petsc4py.PETSc`` initialises PETSc
with whatever ``sys.argv`` holds, which must not happen before :func:`init_petsc` has run.
"""
from __future__ import annotations

import sys
from types import ModuleType
from typing import Any, Optional, Sequence

# Arguments PETSc was started with (None: not started by us), and the options this module
# wrote as defaults with the value written. A later default may replace one of ours, never
# one the user gave.
_STATE: dict = {"init_args": None}
_OURS: dict[str, str] = {}


def _option_names(argv: Sequence[str]) -> list[str]:
    """The option names (without dash) in a PETSc argument list; values are skipped."""
    return [a.lstrip("-") for a in argv
            if a.startswith("-") and len(a) > 1 and not _is_number(a)]


def _is_number(token: str) -> bool:
    """True for tokens such as ``-1`` or ``-1e-3``: option values, not option names."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def _quote(token: str) -> str:
    """Protect a token with spaces for ``PetscOptionsInsertString`` (it honours quotes)."""
    return f'"{token}"' if any(ch.isspace() for ch in token) else token


def init_petsc(argv_petsc: Sequence[str] = (), comm: Any = None) -> ModuleType:
    """Initialise PETSc once with ``argv_petsc`` on ``comm`` and return the ``PETSc`` module.

    Idempotent. If PETSc is already running (a second call, or someone imported
    ``petsc4py.PETSc`` first), arguments that differ from the start-up ones are inserted into
    the options database instead, so they still win over defaults; options read only at
    start-up (``-log_view``) then have no effect.
    """
    import petsc4py
    import petsc4py.lib
    argv = [str(a) for a in argv_petsc]
    # Loading the extension does not start PETSc; importing petsc4py.PETSc would.
    already = petsc4py.lib.ImportPETSc(None).Sys.isInitialized()
    if not already:
        # the program name only: ``python -c`` leaves "-c" there, which PETSc would take
        # for an option
        prog = sys.argv[0] if sys.argv and sys.argv[0] and not sys.argv[0].startswith("-") \
            else "cisph_par"
        petsc4py.init([prog] + argv, comm=comm)
        _STATE["init_args"] = list(argv)
    from petsc4py import PETSc
    if already and argv and argv != _STATE["init_args"]:
        # Started earlier: only the options database can still take these.
        PETSc.Options().insertString(" ".join(_quote(a) for a in argv))
    for name in _option_names(argv):
        _OURS.pop(name, None)      # the user has spoken: no later default may touch it
    return PETSc


def _format(value: Any) -> str:
    """Render a config value the way PETSc's option parser reads it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def user_gave(name: str) -> bool:
    """True if option ``name`` (no dash, prefix included) is set and was not set by us."""
    from petsc4py import PETSc
    opts = PETSc.Options()
    key = name.lstrip("-")
    if not opts.hasName(key):
        return False
    return key not in _OURS or opts.getString(key, "") != _OURS[key]


def set_default(prefix: str, key: str, value: Any) -> bool:
    """Set option ``prefix + key`` to ``value`` unless the user gave it; True if set.

    ``set_default("ppe_", "ksp_type", "bcgs")`` writes ``-ppe_ksp_type bcgs`` when the
    command line has no ``-ppe_ksp_type``. ``value=None`` leaves PETSc's own default.
    """
    if value is None:
        return False
    from petsc4py import PETSc
    name = f"{prefix}{key}".lstrip("-")
    if user_gave(name):
        return False
    text = _format(value)
    PETSc.Options().setValue(name, text)
    _OURS[name] = text
    return True


def clear_defaults(prefix: Optional[str] = None) -> None:
    """Remove the defaults this module wrote (all, or those under ``prefix``).

    For tests and for a process that builds solvers from several scenes in turn; options
    the user gave stay.
    """
    from petsc4py import PETSc
    opts = PETSc.Options()
    for name in list(_OURS):
        if prefix is None or name.startswith(prefix.lstrip("-")):
            if opts.hasName(name) and opts.getString(name, "") == _OURS[name]:
                opts.delValue(name)
            del _OURS[name]


def unused_options() -> list[str]:
    """The options the user gave that no PETSc object has read (``-name value``), as
    ``-options_left`` would list them at exit, without its whole option table.

    petsc4py 3.18 has no binding for ``PetscOptionsLeftGet``, so it is called through ctypes
    in the PETSc library petsc4py loaded; [] if that library cannot be found."""
    import ctypes

    from petsc4py import PETSc
    lib = _petsc_library()
    if lib is None:
        return []
    import numpy as np
    n = ctypes.c_int(0) if np.dtype(PETSc.IntType).itemsize == 4 else ctypes.c_int64(0)
    names, values = ctypes.POINTER(ctypes.c_char_p)(), ctypes.POINTER(ctypes.c_char_p)()
    if lib.PetscOptionsLeftGet(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values)):
        return []
    left = []
    for k in range(n.value):
        name = names[k].decode()
        if name in _OURS:          # a scene default for a solver part this run does not use
            continue
        value = values[k].decode() if values[k] is not None else ""
        left.append(f"-{name} {value}".strip())
    lib.PetscOptionsLeftRestore(None, ctypes.byref(n), ctypes.byref(names), ctypes.byref(values))
    return left


def _petsc_library():
    """The PETSc shared library mapped into this process (the one petsc4py uses), or None."""
    import ctypes
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "/libpetsc" in ln and ".so" in ln})
    except OSError:
        return None
    return ctypes.CDLL(paths[0]) if paths else None
