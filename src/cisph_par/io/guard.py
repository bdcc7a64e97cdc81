"""Collective output that cannot hang: a write that fails on one rank fails on every rank.

Why: parallel HDF5 writes are collective. When a write fails on one rank only (its share hit
a full disk, its node lost the file system), that rank used to unwind and close the file
while the others went on to the next collective write, and the job waited for ever. Here
every collective call of an output is followed by an agreement: each rank contributes its own
error (or none), and if any rank has one, every rank raises the same
:class:`~cisph_par.errors.OutputFailure` (exit status 5) with the first failing rank's message.

The agreement is a non-blocking all-reduce, polled. A rank with an error waits for the others
at most :data:`AGREE_TIMEOUT` seconds: if they do not arrive (they are inside a collective
call the failing rank will never join), it prints its one line and aborts the job, so a
failure ends the run within seconds whatever the other ranks were doing.
"""
from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator, Optional

import numpy as np

from ..errors import OutputFailure

# seconds a failing rank waits for the others to reach the agreement before aborting the job
AGREE_TIMEOUT = 5.0


# set when an HDF5 file was abandoned after a failed write (see collective_file): HDF5 would
# hang or crash closing it, so the command line ends such a process with os._exit once its
# one line is printed
_poisoned = False
_kept: list = []


def poisoned() -> bool:
    """True once an output file was abandoned after a failed write (:func:`collective_file`)."""
    return _poisoned


def check_space(comm, path: str, what: str, nbytes: int) -> None:
    """Collective: OutputFailure on every rank unless the disk holding ``path`` has room for
    ``nbytes`` more (rank 0 asks, with 64 KiB and 2% to spare for the file's metadata).

    Why before the write: a write that fills the disk leaves HDF5 with a file it can neither
    finish nor close (it crashes at exit), so the common failure is caught while nothing has
    been touched."""
    err = None
    if comm.rank == 0:
        try:
            st = os.statvfs(os.path.dirname(os.path.abspath(path)))
            free, need = st.f_bavail * st.f_frsize, int(1.02 * nbytes) + (1 << 16)
            if free < need:
                err = (f"{path}: cannot {what}: {need / 1e6:.3g} MB needed, {free / 1e6:.3g} MB "
                       "free on its disk")
        except OSError:
            pass  # the file system cannot tell: the write itself will find out
    err = comm.bcast(err)
    if err:
        raise OutputFailure(err)


def first_line(exc: BaseException) -> str:
    """A one-line description of ``exc`` for an error message (with its errno text if any)."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename is None:
        return exc.strerror
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _abort(comm, message: str) -> None:
    """One line, then end every rank of the job (the others are stuck in a collective call)."""
    print(f"cisph_par: error (rank {comm.rank}): {message}; the other ranks did not answer "
          f"within {AGREE_TIMEOUT:g} s, aborting the job", file=sys.stderr, flush=True)
    comm.Abort(OutputFailure.exit_code)


def agree(comm, err: Optional[str]) -> None:
    """Collective: raise :class:`OutputFailure` on every rank if ``err`` is set on any rank.

    The message is that of the lowest rank with an error, prefixed by its rank on more than
    one rank. A rank with an error gives up waiting after :data:`AGREE_TIMEOUT` seconds and
    aborts the job (see the module's docstring)."""
    if comm.size == 1:
        if err:
            raise OutputFailure(err)
        return
    from mpi4py import MPI
    mine = np.array([comm.rank if err else comm.size], dtype=np.int64)
    first = np.empty(1, dtype=np.int64)
    req = comm.Iallreduce(mine, first, op=MPI.MIN)
    if err:     # only a failing rank may find the others gone: it polls, with a deadline
        deadline, pause = time.monotonic() + AGREE_TIMEOUT, 1e-5
        while not req.Test():
            if time.monotonic() > deadline:
                _abort(comm, err)
            time.sleep(pause)
            pause = min(2 * pause, 1e-3)
    else:
        req.Wait()
    r = int(first[0])
    if r < comm.size:
        msg = comm.bcast(err if comm.rank == r else None, root=r)
        raise OutputFailure(f"rank {r}: {msg}" if comm.size > 1 else msg)


@contextmanager
def agreed(comm, path: str, what: str) -> Iterator[None]:
    """Run the body on every rank; if it raised on any rank, raise OutputFailure on all.

    The message is ``"<path>: cannot <what>: <cause>"``. An :class:`OutputFailure` from
    inside (an agreement already made) passes through unchanged."""
    err = None
    try:
        yield
    except OutputFailure:
        raise
    except Exception as exc:  # OSError, h5py's RuntimeError/ValueError, a bug: all end alike
        err = f"{path}: cannot {what}: {first_line(exc)}"
    agree(comm, err)


@contextmanager
def collective_file(comm, path: str, mode: str, what: str,
                    opener: Callable[[str, str, object], object]) -> Iterator[object]:
    """Open ``path`` with ``opener(path, mode, comm)`` on every rank, run the body, close it;
    each of the three agreed, so no rank leaves the others inside a collective call.

    After a failure the file is abandoned on every rank, not closed: HDF5, after a failed
    write, can hang in the collective close or crash freeing the file's objects. Everything
    it holds is kept and the process marked :func:`poisoned`; the command line ends it as
    soon as its one line is out."""
    with agreed(comm, path, f"open it to {what}"):
        f = opener(path, mode, comm)
    try:
        with agreed(comm, path, what):
            yield f
        with agreed(comm, path, what):
            f.close()  # the last metadata is flushed here: a full disk often shows only now
    except OutputFailure as exc:
        global _poisoned
        _poisoned = True
        _kept.append((f, exc))  # the exception's frames hold the file's datasets: keep them
        raise
