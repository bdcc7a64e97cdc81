"""Restarting a run: is the checkpoint this scene's, may the restart change what it asks,
the simulation rebuilt from the checkpoint on any number of ranks, and the command that
resumes a stopped run (the one that was run, with ``--restart``)."""
from __future__ import annotations

import dataclasses
import os
import shlex
import sys
import tomllib
from pathlib import Path

import numpy as np

from .config import Config, from_dict
from .errors import InputError


# What a restart may change: when and how long to run, the solver, the output, the reference.
# Everything that defines the particles and their physics must be the checkpoint's own.
_SAME_ON_RESTART = {"scene": "scene", "domain": "domain", "regions": "region", "walls": "wall",
                    "phases": "phase", "ambient": "ambient", "physics": "physics",
                    "surface_tension": "surface_tension"}


class _Text(str):
    """A description, shown without quotes in a message."""

    def __repr__(self) -> str:
        return str(self)


def _first_difference(a, b, path: str):
    """(key path, value in a, value in b) of the first difference of two config values."""
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        for f in dataclasses.fields(a):
            d = _first_difference(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
            if d:
                return d
        return None
    if isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys():
        for k in a:
            d = _first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if (isinstance(a, tuple) and isinstance(b, tuple) and len(a) != len(b)
            and any(dataclasses.is_dataclass(x) for x in a + b)):
        return path, _Text(f"{len(a)} entries"), _Text(f"{len(b)} entries")
    if (isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b)
            and any(dataclasses.is_dataclass(x) for x in a)):
        for k, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{k}]")
            if d:
                return d
        return None
    return None if a == b else (path, a, b)


def _check_same_scene(cfg: Config, meta: dict, path: str) -> None:
    """InputError unless the checkpoint was written by this scene (name, geometry, physics)."""
    if meta.get("scene") != cfg.scene.name:
        raise InputError(f"{path}: checkpoint of scene '{meta.get('scene')}', "
                         f"not of '{cfg.scene.name}'")
    text = meta.get("scene_toml")
    if not isinstance(text, str):
        return                      # an early checkpoint without its scene: the name must do
    try:
        old = from_dict(tomllib.loads(text), base=Path(cfg.source).parent)
    except (tomllib.TOMLDecodeError, InputError) as exc:
        raise InputError(f"{path}: the scene stored in the checkpoint is not valid "
                         f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})")
    for attr, key in _SAME_ON_RESTART.items():
        d = _first_difference(getattr(old, attr), getattr(cfg, attr), key)
        if d:
            where, was, now = d
            raise InputError(f"{path}: checkpoint of another scene: {where} is {was!r} there, "
                             f"{now!r} here (a restart may change only time, solver, output "
                             "and reference)")


def _restart_meta(cfg: Config, path: str, comm) -> dict:
    """Rank 0 checks the checkpoint's layout and scene; every rank gets the same verdict."""
    from .io import checkpoint_meta
    verdict = None
    if comm.rank == 0:
        try:
            meta = checkpoint_meta(path)
            _check_same_scene(cfg, meta, path)
            if not (isinstance(meta.get("t"), (int, float)) and isinstance(meta.get("step"), int)):
                raise InputError(f"{path}: not a valid checkpoint: its meta has no time or step")
            _check_t_end(cfg, float(meta["t"]), path)
            verdict = (meta, None)
        except InputError as exc:
            verdict = (None, str(exc))
    meta, err = comm.bcast(verdict)
    if err:
        raise InputError(err)
    return meta


def _check_t_end(cfg: Config, t: float, path: str) -> None:
    """A restart must have time left to run: the loop would end at once, silently, otherwise."""
    t_end = cfg.time.t_end
    if t >= t_end * (1 - 1e-12):
        raise InputError(f"{path}: the checkpoint is at t = {t:g} and time.t_end = {t_end:g}: "
                         "nothing to run (set a later time.t_end)")


RESTART_FIELDS = ("x", "v", "m", "rho", "p", "phase", "gid")   # what a step reads


def _restart(cfg: Config, path: str, comm, petsc_args: list):
    """A Simulation continued from a checkpoint, on any number of ranks."""
    from .integrator import Simulation
    from .io import load_checkpoint
    from .parallel import Decomposition
    from .particles import Particles
    fields, meta = load_checkpoint(comm, path)
    _check_same_scene(cfg, meta, path)     # the same on every rank: meta is rank 0's
    missing = [k for k in RESTART_FIELDS if k not in fields]   # names: the same on all ranks
    if missing or fields["x"].shape[1:] != (cfg.scene.dim,):
        raise InputError(f"{path}: not a valid checkpoint of this scene: "
                         + (f"no field(s) {', '.join(missing)}" if missing
                            else f"positions of shape {fields['x'].shape[1:]}"))
    x_all = np.concatenate(comm.allgather(fields["x"]))
    dec = Decomposition.from_points(x_all, comm.size, cfg.domain.lower, cfg.domain.upper,
                                    cfg.domain.periodic)
    parts = Particles(cfg.scene.dim, fields)
    sim = Simulation(cfg, comm, petsc_args, parts=parts, dec=dec)
    sim.t, sim.step_no = float(meta["t"]), int(meta["step"])
    return sim, meta


LAUNCHERS = ("mpirun", "mpiexec", "orterun", "prterun", "mpiexec.hydra", "srun")


def _program() -> list:
    """How this process started cisph_par (``.venv/bin/python -m cisph_par``, as typed), or
    this interpreter with ``-m cisph_par`` when it was called otherwise (from a script)."""
    orig, argv = list(getattr(sys, "orig_argv", [])), sys.argv
    n = len(argv) - 1
    if len(orig) > n >= 0 and orig[len(orig) - n:] == argv[1:]:
        prefix = orig[:len(orig) - n]
        if prefix[-2:] == ["-m", "cisph_par"]:
            return prefix
    return [sys.executable, "-m", "cisph_par"]


def _launcher(comm, program: list) -> list:
    """The MPI launcher's part of the command that started this rank (its options kept,
    e.g. ``--oversubscribe``), read from the parent process; ``mpirun -n N`` otherwise."""
    try:
        with open(f"/proc/{os.getppid()}/cmdline", "rb") as fh:
            parent = [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        parent = []
    if parent and os.path.basename(parent[0]) in LAUNCHERS and program[0] in parent:
        return parent[:parent.index(program[0])]
    return ["mpirun", "-n", str(comm.size)] if comm.size > 1 else []


def _resume_command(cfg: Config, args, petsc_args: list, out: Path, comm) -> str:
    """The command that continues this run from its checkpoint: the one that was run, with
    ``--restart`` in place of ``--overwrite``."""
    program = _program()
    cmd = program + ["run", str(cfg.source), "--out", str(out)]
    for a in args.set:
        cmd += ["--set", a]
    cmd += ["--restart", str(out / "checkpoint.h5")] + (["--quiet"] if args.quiet else [])
    cmd += list(petsc_args)
    return shlex.join(_launcher(comm, program) + cmd)
