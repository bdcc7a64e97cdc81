"""The run directory: what marks a run, its id, its lock, and the verdict on reusing it.

A directory that holds a run is refused unless the user says ``--overwrite`` (the old run's
files removed first, so nothing of it is spliced into the new one) or ``--restart`` from that
run's own checkpoint (the run id in the checkpoint must be the directory's). Rank 0 takes an
exclusive lock on ``DIR/.lock`` for the whole run, so two runs cannot write one directory at
once. Every verdict is made on rank 0 and broadcast.
"""
from __future__ import annotations

import errno
import fcntl
import os
import uuid
from pathlib import Path

from .config import Config, dumps
from .errors import InputError


RUN_MARKERS = ("scene.toml", "series.csv", "fields.h5", "checkpoint.h5", "summary.json", "run_id")
RUN_FILES = RUN_MARKERS + ("fields.xdmf", "validation.json", "fig2.png", "fig3.png")
LOCK_FILE = ".lock"


def _dir_error(out: Path, exc: OSError) -> str:
    return f"--out {out}: cannot write the run directory ({exc.strerror or exc})"


class _DirLock:
    """Rank 0's exclusive ``flock`` on ``DIR/.lock``, held until :meth:`release`; every rank
    gets the verdict. The file stays (removing it would let two runs lock two files)."""

    def __init__(self, out: Path, comm):
        self.fd = None
        err = self._take(out) if comm.rank == 0 else None
        err = comm.bcast(err)
        if err:
            raise InputError(err)

    def _take(self, out: Path) -> str | None:
        try:
            out.mkdir(parents=True, exist_ok=True)
            fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            return _dir_error(out, exc)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return f"--out {out}: another run is using {out} (it holds {out / LOCK_FILE})"
            return f"--out {out}: cannot lock the run directory ({exc.strerror or exc})"
        self.fd = fd
        return None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)       # closing releases the lock
            self.fd = None


def _read_run_id(out: Path) -> str | None:
    try:
        return (out / "run_id").read_text().strip() or None
    except FileNotFoundError:
        return None


def _restart_verdict(out: Path, path: str, ckpt_id: str | None) -> str | None:
    """None when the checkpoint ``path`` continues the run held in ``out``, else the error."""
    dir_id = _read_run_id(out)
    if ckpt_id == dir_id:       # the same run, or an older run and checkpoint without ids
        return None
    if ckpt_id is None:
        return (f"{path}: checkpoint without a run id (an older one), but {out} holds run "
                f"{dir_id}: restart it into a new --out directory")
    held = f"run {dir_id}" if dir_id else "an older run without a run id"
    return (f"{path}: checkpoint of run {ckpt_id}, but {out} holds {held}: restart from "
            f"{out / 'checkpoint.h5'} or into a new --out directory")


def _dir_verdict(out: Path, args, ckpt_id: str | None) -> str | None:
    """Rank 0, under the lock: may this run write into ``out``? Removes an old run on
    ``--overwrite``. Returns the error message or None."""
    held = [n for n in RUN_MARKERS if (out / n).exists()]
    if not held:
        return None
    if args.restart:
        return _restart_verdict(out, args.restart, ckpt_id)
    if getattr(args, "overwrite", False):
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
            (out / f"{name}.tmp").unlink(missing_ok=True)
        return None
    return (f"--out {out}: already holds a run ({', '.join(held)}); pass --overwrite to replace "
            f"it or --restart {out / 'checkpoint.h5'} to continue it")


def _check_dir(out: Path, args, meta: dict, comm) -> str | None:
    """Rank 0 judges the run directory; every rank gets the verdict and this run's id (the
    checkpoint's on a restart, None for an older checkpoint without one; else a new one)."""
    verdict = None
    if comm.rank == 0:
        ckpt_id = meta.get("run_id") if args.restart else None
        ckpt_id = str(ckpt_id) if ckpt_id else None
        try:
            err = _dir_verdict(out, args, ckpt_id)
        except OSError as exc:
            err = _dir_error(out, exc)
        verdict = (err, ckpt_id if args.restart else uuid.uuid4().hex)
    err, run_id = comm.bcast(verdict)
    if err:
        raise InputError(err)
    return run_id


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _prepare_dir(cfg: Config, out: Path, comm, run_id: str | None) -> None:
    """Rank 0 writes ``run_id`` (unless None: an older run) and ``scene.toml``; every rank
    gets the verdict. The directory exists already: the lock is in it."""
    err = None
    if comm.rank == 0:
        try:
            if run_id is not None:
                _write_atomic(out / "run_id", run_id + "\n")
            _write_atomic(out / "scene.toml", dumps(cfg.raw))
        except OSError as exc:
            err = _dir_error(out, exc)
    err = comm.bcast(err)
    if err:
        raise InputError(err)
