"""The pressure Poisson solve: a distributed PETSc AIJ matrix and one KSP (prefix ``ppe_``).

The caller assembles the owned liquid rows as a local CSR with global column numbers (rows
are numbered contiguously per rank by an exscan of the local row counts). This module
turns it into an MPIAIJ matrix with exact preallocation, keeps that matrix while the
sparsity pattern is unchanged (only the values are rewritten), and solves with the last
pressure as the initial guess. A solve that does not converge raises ``UnstableRun``.

PETSc is imported lazily (through :mod:`cisph_par.petsc_options`), so importing this module
does not start PETSc.
"""
from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from cisph_par.errors import InputError, UnstableRun
from cisph_par.petsc_options import init_petsc, set_default, user_gave

PREFIX = "ppe_"

# solver_cfg attribute -> (PETSc option under the prefix, fallback when the attribute is absent)
_CFG_OPTIONS = (
    ("ksp_type", "ksp_type", "bcgs"),
    ("pc_type", "pc_type", "gamg"),
    ("rtol", "ksp_rtol", 1e-8),
    ("atol", "ksp_atol", None),
    ("max_it", "ksp_max_it", None),
)


def reason_name(PETSc: Any, code: int) -> str:
    """Name of a KSP converged/diverged reason code, e.g. -3 -> ``DIVERGED_MAX_IT``."""
    names = {}
    for attr in dir(PETSc.KSP.ConvergedReason):
        if attr.startswith(("CONVERGED_", "DIVERGED_")):
            # Aliases share a code (CONVERGED_RTOL_NORMAL...); the first spelling wins.
            names.setdefault(int(getattr(PETSc.KSP.ConvergedReason, attr)), attr)
    return names.get(int(code), f"reason {int(code)}")


def petsc_error_message(exc: Exception) -> str:
    """One line from a ``PETSc.Error``: PETSc's own last message, else the error code.

    Its text is PETSc's traceback, one ``[rank] ...`` line per frame, the message last.
    """
    lines = [ln.split("]", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
    code = getattr(exc, "ierr", None)
    last = lines[-1] if lines else ""
    return f"{last} (PETSc error code {code})" if last else f"PETSc error code {code}"


def diag_offdiag_counts(indptr: np.ndarray, cols: np.ndarray, row_start: int,
                        n_local: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-row counts of entries inside / outside the diagonal block of the local rows.

    The diagonal block is columns ``[row_start, row_start + n_local)`` (square layout).
    Exact when no row repeats a column; repeats are summed by the insertion and only
    cost unused preallocation, which the assembly squeezes out.
    """
    inside = (cols >= row_start) & (cols < row_start + n_local)
    csum = np.concatenate(([0], np.cumsum(inside, dtype=np.int64)))
    d_nnz = csum[indptr[1:]] - csum[indptr[:-1]]
    o_nnz = np.diff(indptr) - d_nnz
    return d_nnz, o_nnz


class PPESolver:
    """A distributed linear solver for the PPE, reused over the time steps of a run.

    Parameters
    ----------
    comm : mpi4py communicator over which the matrix is distributed (all ranks call).
    solver_cfg : object with ``ksp_type``, ``pc_type``, ``rtol``, ``atol``, ``max_it``
        (``cisph_par.config.Solver``); these are defaults, the command line wins.
    petsc_args : the PETSc part of the command line (``-ppe_ksp_type gmres ...``).

    After a solve: ``last_iterations``, ``last_residual`` (the norm the KSP tested: the
    preconditioned one for left-preconditioned bcgs/gmres, as ``-ppe_ksp_monitor`` shows).
    ``n_builds``, ``n_value_updates`` and ``n_ksp_created`` count the matrix rebuilds,
    the value-only updates and the KSPs made (a new one when the row layout changes).
    """

    def __init__(self, comm: Any, solver_cfg: Any, petsc_args: Sequence[str] = ()) -> None:
        self.PETSc = init_petsc(list(petsc_args), comm)
        self.comm = comm
        self.solver_cfg = solver_cfg
        self.reusing_preconditioner = False
        self.ksp = self._new_ksp()
        self.mat: Optional[Any] = None
        self._x: Optional[Any] = None
        self._b: Optional[Any] = None
        self._pattern: Optional[tuple] = None
        self._order: Optional[np.ndarray] = None     # long rows: their entries in column order
        self.last_residual = float("nan")
        self.last_iterations = 0
        self.n_builds = 0
        self.n_value_updates = 0
        self.n_ksp_created = 1

    def _new_ksp(self) -> Any:
        """A KSP with prefix ``ppe_`` configured from the options database.

        Options are read here, at creation, not per solve; a bad option is an input error.
        This solver's defaults are written again first: another solver in the process may
        have written its own since (a default never overrides the command line).
        """
        PETSc = self.PETSc
        for attr, option, fallback in _CFG_OPTIONS:
            set_default(PREFIX, option, getattr(self.solver_cfg, attr, fallback))
        ksp = PETSc.KSP().create(comm=self.comm)
        ksp.setOptionsPrefix(PREFIX)
        try:
            ksp.setFromOptions()
        except PETSc.Error as exc:
            ksp.destroy()
            raise InputError(f"bad PETSc option for the PPE solver (prefix -{PREFIX}): "
                             f"{petsc_error_message(exc)}") from None
        _check_max_it(PETSc, ksp)
        # The caller passes the last pressure: a good guess saves most iterations (a direct
        # solve, preonly, takes none)
        ksp.setInitialGuessNonzero(ksp.getType() != "preonly")
        ksp.getPC().setReusePreconditioner(self.reusing_preconditioner)
        return ksp

    # ----------------------------------------------------------------------------- options
    def reuse_preconditioner(self, flag: bool = True) -> None:
        """Keep the preconditioner across value changes (cheaper set-up, more iterations)."""
        self.ksp.getPC().setReusePreconditioner(bool(flag))
        self.reusing_preconditioner = bool(flag)    # petsc4py 3.18 has no getter

    @property
    def ksp_type(self) -> str:
        """The KSP type in use (after the options were read)."""
        return self.ksp.getType()

    @property
    def pc_type(self) -> str:
        """The preconditioner type in use."""
        return self.ksp.getPC().getType()

    # ------------------------------------------------------------------------------ matrix
    def _layout_flags(self, pattern_version: int, row_start: int, n_global: int,
                      indptr: np.ndarray, cols: np.ndarray) -> tuple[bool, bool]:
        """(keep the matrix, keep the KSP), decided on all ranks together.

        The matrix is kept when the caller's version number is unchanged and the local CSR
        structure is the one it was built from (a cheap comparison that turns a caller's
        slip into a rebuild instead of a PETSc "new nonzero" error). The KSP is kept when
        the row layout is unchanged; one MPI_MIN makes both decisions identical everywhere.
        """
        flags = np.array([0, 1], dtype=np.int32)     # a KSP without operators is kept
        if self._pattern is not None:
            version, start, n_glob, old_ptr, old_cols = self._pattern
            same_layout = start == row_start and n_glob == n_global and \
                old_ptr.size == indptr.size
            flags[1] = same_layout
            flags[0] = same_layout and version == pattern_version and \
                np.array_equal(old_ptr, indptr) and np.array_equal(old_cols, cols)
        from mpi4py import MPI
        self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MIN)
        return bool(flags[0]), bool(flags[1])

    def _build(self, row_start: int, n_global: int, indptr: np.ndarray, cols: np.ndarray,
               vals: np.ndarray, keep_ksp: bool) -> None:
        """Create the MPIAIJ matrix with exact preallocation, fill it, hand it to the KSP."""
        PETSc = self.PETSc
        n_local = indptr.size - 1
        d_nnz, o_nnz = diag_offdiag_counts(indptr, cols, row_start, n_local)
        self._destroy_mat()
        mat = PETSc.Mat().createAIJ(
            size=((n_local, n_global), (n_local, n_global)),
            nnz=(d_nnz.astype(PETSc.IntType), o_nnz.astype(PETSc.IntType)), comm=self.comm)
        # A preallocation slip must fail loudly, not slow every step with mallocs.
        mat.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        # Rows are set only by their owner: the assembly needs no stash exchange.
        mat.setOption(PETSc.Mat.Option.NO_OFF_PROC_ENTRIES, True)
        self._check_row_start(mat, row_start)
        # PETSc searches each entry's place in its row: in long rows (3D, ~80 entries) it
        # inserts them 2-4 times faster in column order, in short ones (2D, ~25) no faster.
        # The caller's order is the pairs'; the column order is found here, once per
        # pattern (a sort that costs about a third of a 3D step), and kept for the updates.
        self._order, given = None, (cols, vals)
        if cols.size > SORTED_ROWS_FROM * max(n_local, 1):
            self._order = np.lexsort((cols, np.repeat(np.arange(n_local), np.diff(indptr))))
            given = (cols[self._order], vals[self._order])
        self._fill(mat, indptr, *given, fresh=True)
        self.mat = mat
        self._x, self._b = mat.createVecs()
        if not keep_ksp:
            # PETSc refuses new sizes on a set-up PC, and KSPReset does not clear GAMG's
            # level operators in 3.18, so rows that migrated need a new KSP (same options).
            self.ksp.destroy()
            self.ksp = self._new_ksp()
            self.n_ksp_created += 1
        # Same sizes: PETSc sees the new pattern and sets the PC up again, unless the
        # caller asked to reuse it.
        self.ksp.setOperators(mat, mat)
        self._pattern = (None, row_start, n_global, indptr.copy(), cols.copy())
        self.n_builds += 1

    def _check_row_start(self, mat: Any, row_start: int) -> None:
        """Raise on every rank if any rank's ``row_start`` is not PETSc's ownership start."""
        from mpi4py import MPI
        bad = np.array([mat.getOwnershipRange()[0] != row_start], dtype=np.int32)
        self.comm.Allreduce(MPI.IN_PLACE, bad, op=MPI.MAX)
        if bad[0]:
            mat.destroy()
            raise ValueError("PPE rows are not numbered contiguously by rank (an exscan of "
                             "the local row counts); some rank's row_start is off")

    def _fill(self, mat: Any, indptr: np.ndarray, cols: np.ndarray, vals: np.ndarray,
              fresh: bool = False) -> None:
        """Write the local CSR into ``mat``; entries repeated in a row are summed.

        Adding into a zeroed matrix accepts unsorted columns and repeats alike, so the
        caller's pair order needs no sorting. A fresh matrix is zero already.
        """
        if not fresh:
            mat.zeroEntries()
        mat.setValuesCSR(indptr, cols, vals, addv=self.PETSc.InsertMode.ADD_VALUES)
        mat.assemble()

    def _destroy_mat(self) -> None:
        """Free the matrix and its vectors (collective)."""
        for obj in (self.mat, self._x, self._b):
            if obj is not None:
                obj.destroy()
        self.mat = self._x = self._b = None
        self._pattern = None

    # ------------------------------------------------------------------------------- solve
    def solve(self, row_start: int, n_global: int, indptr: np.ndarray, cols: np.ndarray,
              vals: np.ndarray, rhs: np.ndarray, x0: Optional[np.ndarray],
              pattern_version: int, step: int) -> tuple[np.ndarray, int]:
        """Solve ``A x = rhs`` for the local rows ``[row_start, row_start + len(rhs))``.

        ``indptr, cols, vals`` are the local CSR (global column numbers, any order within a
        row). With ``pattern_version`` equal to the previous call's, the matrix is kept and
        only its values replaced. Collective. Returns the local solution (a copy) and the
        iteration count; raises ``UnstableRun`` when the KSP diverges.
        """
        PETSc = self.PETSc
        if n_global > np.iinfo(PETSc.IntType).max:
            raise ValueError(f"{n_global} PPE rows exceed this PETSc build's "
                             f"{np.dtype(PETSc.IntType).name} indices")
        indptr, cols, vals, rhs = _checked_csr(PETSc, indptr, cols, vals, rhs)
        keep_mat, keep_ksp = self._layout_flags(pattern_version, row_start, n_global,
                                                indptr, cols)
        if keep_mat:
            order = self._order
            if order is None:
                self._fill(self.mat, indptr, cols, vals)
            else:
                self._fill(self.mat, indptr, cols[order], vals[order])
            self.n_value_updates += 1
        else:
            self._build(row_start, n_global, indptr, cols, vals, keep_ksp)
        self._pattern = (pattern_version,) + self._pattern[1:]
        self._b.setArray(rhs)
        if x0 is None:
            self._x.set(0.0)
        else:
            self._x.setArray(np.asarray(x0, dtype=PETSc.ScalarType).reshape(rhs.shape))
        try:
            self.ksp.solve(self._b, self._x)
        except PETSc.Error as exc:
            raise UnstableRun(f"PPE solver failed at step {step}: "
                              f"{petsc_error_message(exc)}") from None
        return self._result(step)

    def _result(self, step: int) -> tuple[np.ndarray, int]:
        """Record iterations and residual; raise ``UnstableRun`` on a negative reason."""
        reason = int(self.ksp.getConvergedReason())
        its = int(self.ksp.getIterationNumber())
        self.last_iterations = its
        self.last_residual = float(self.ksp.getResidualNorm())
        if reason < 0:
            raise UnstableRun(
                f"PPE solver diverged at step {step}: {reason_name(self.PETSc, reason)} after "
                f"{its} iterations (residual {self.last_residual:.3e}, rhs norm "
                f"{self._b.norm():.3e}, {self.ksp_type}/{self.pc_type})")
        if reason == self.PETSc.KSP.ConvergedReason.CONVERGED_ITS:
            self._check_unchecked(step, its)
        return self._x.getArray(readonly=True).copy(), its

    def _check_unchecked(self, step: int, its: int) -> None:
        """A solve that stopped at its iteration count without testing convergence
        (``preonly``, or ``-ppe_ksp_norm_type none``): test the true residual here, against
        the solver's own tolerances, so an unconverged solve is never passed silently."""
        r = self._b.duplicate()
        self.mat.mult(self._x, r)
        r.aypx(-1.0, self._b)                       # r = b - A x
        rnorm, bnorm = r.norm(), self._b.norm()
        r.destroy()
        rtol, atol, _, _ = self.ksp.getTolerances()
        self.last_residual = float(rnorm)
        if not rnorm <= max(rtol * bnorm, atol):
            raise UnstableRun(
                f"PPE solver did not converge at step {step}: it stopped after {its} "
                f"iterations without a convergence test ({self.ksp_type}, norm type none?) and "
                f"its true residual {rnorm:.3e} exceeds rtol {rtol:g} x rhs norm {bnorm:.3e}")

    def close(self) -> None:
        """Destroy the PETSc objects (collective); the solver is unusable afterwards."""
        self._destroy_mat()
        if self.ksp is not None:
            self.ksp.destroy()
            self.ksp = None

    def __enter__(self) -> "PPESolver":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _check_max_it(PETSc: Any, ksp: Any) -> None:
    """InputError if the user's ``-ppe_ksp_max_it`` does not fit PETSc's integers: PETSc
    wraps a value of 2^31 or more (4294967297 became 1 iteration, then "diverged")."""
    text = PETSc.Options().getString(f"{PREFIX}ksp_max_it", "")
    if not user_gave(f"{PREFIX}ksp_max_it") or not text.strip().lstrip("+-").isdigit():
        return                      # ours (checked in the config), or PETSc's parser judged it
    top = int(np.iinfo(PETSc.IntType).max)
    if abs(int(text)) > top:
        read = ksp.getTolerances()[3]
        ksp.destroy()
        raise InputError(f"-{PREFIX}ksp_max_it {text}: more than this PETSc's integers hold "
                         f"({top}); PETSc would read it as {read}")


# Mean entries per PPE row above which a row's entries go to PETSc in column order (_build)
SORTED_ROWS_FROM = 40


def _checked_csr(PETSc: Any, indptr: np.ndarray, cols: np.ndarray, vals: np.ndarray,
                 rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The local CSR in PETSc's integer and scalar types, with its shapes checked."""
    rhs = np.ascontiguousarray(rhs, dtype=PETSc.ScalarType).ravel()
    indptr = np.ascontiguousarray(indptr, dtype=PETSc.IntType).ravel()
    cols = np.ascontiguousarray(cols, dtype=PETSc.IntType).ravel()
    vals = np.ascontiguousarray(vals, dtype=PETSc.ScalarType).ravel()
    if indptr.size != rhs.size + 1:
        raise ValueError(f"PPE CSR has {indptr.size - 1} rows but the rhs {rhs.size}")
    if indptr[0] != 0 or indptr[-1] != cols.size or cols.size != vals.size or \
            np.any(indptr[1:] < indptr[:-1]):
        raise ValueError("PPE CSR is inconsistent: indptr must run from 0 to len(cols) "
                         "without decreasing, and cols and vals must have the same length")
    return indptr, cols, vals, rhs
