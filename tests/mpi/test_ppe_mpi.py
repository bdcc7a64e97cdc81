"""Parallel checks of the PPE solver: run with ``mpirun -n N python -m pytest tests/mpi``.

A 2D Poisson problem on an n x n grid is split into contiguous, uneven row blocks (one rank
may own none); the gathered solution must equal scipy's serial direct solve, whatever N.
Every test body runs through :func:`collective`, which gathers each rank's outcome first, so
all ranks pass or fail together and a failure on one rank cannot leave the others waiting.
"""
from __future__ import annotations

import traceback
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

MPI = pytest.importorskip("mpi4py.MPI")
pytest.importorskip("petsc4py")

from cisph_par.errors import UnstableRun  # noqa: E402
from cisph_par.petsc_options import clear_defaults, init_petsc  # noqa: E402
from cisph_par.ppe import PPESolver  # noqa: E402

COMM = MPI.COMM_WORLD
PETSc = init_petsc([], COMM)


def collective(body) -> None:
    """Run ``body()`` on every rank; fail on all ranks if it failed on any, with reasons."""
    try:
        body()
        msg = ""
    except Exception:                           # noqa: BLE001 - reported on all ranks
        msg = f"rank {COMM.rank}: {traceback.format_exc(limit=3)}"
    msgs = [m for m in COMM.allgather(msg) if m]
    assert not msgs, "\n".join(msgs)


def all_true(flag: bool) -> bool:
    """True only if ``flag`` holds on every rank (the same answer everywhere)."""
    return bool(COMM.allreduce(bool(flag), op=MPI.LAND))


def cfg(**kw):
    """A solver config like cisph_par.config.Solver, with overrides."""
    base = dict(ksp_type="bcgs", pc_type="gamg", rtol=1e-12, atol=1e-50, max_it=1000)
    base.update(kw)
    return SimpleNamespace(**base)


def poisson2d(n: int, conv: float = 0.3) -> sp.csr_matrix:
    """Dirichlet 5-point Laplacian on n x n points plus an upwind x-convection (nonsymmetric)."""
    e = np.ones(n)
    t = sp.diags([-e[:-1], 2 * e, -e[:-1]], [-1, 0, 1])
    u = sp.diags([-e[:-1], e], [-1, 0])
    eye = sp.identity(n)
    return (sp.kron(eye, t) + sp.kron(t, eye) + conv * sp.kron(eye, u)).tocsr()


def row_blocks(n_rows: int, empty_rank: bool) -> np.ndarray:
    """Uneven contiguous block sizes, rank r weighted r + 1; optionally rank 0 gets none."""
    weights = np.arange(1, COMM.size + 1, dtype=float)
    if empty_rank and COMM.size > 1:
        weights[0] = 0.0
    counts = np.floor(n_rows * weights / weights.sum()).astype(int)
    counts[-1] += n_rows - counts.sum()
    return counts


def local_system(a: sp.csr_matrix, counts: np.ndarray, seed: int = 1):
    """This rank's rows as CSR (global columns, shuffled within rows) and its row start."""
    start = int(counts[:COMM.rank].sum())                # what the caller's exscan gives
    block = a[start:start + counts[COMM.rank]]
    rng = np.random.default_rng(seed + COMM.rank)
    rows = np.repeat(np.arange(block.shape[0]), np.diff(block.indptr))
    order = np.lexsort((rng.random(block.nnz), rows))
    return start, block.indptr.copy(), block.indices[order], block.data[order]


def gathered(x_local: np.ndarray) -> np.ndarray:
    return np.concatenate(COMM.allgather(x_local))


def rel_err(x, ref) -> float:
    return float(np.abs(x - ref).max() / np.abs(ref).max())


def solve_and_compare(n: int, config, args=(), empty_rank=False, conv=0.3) -> None:
    """Solve the n x n problem distributed; compare (on all ranks) with scipy."""
    a = poisson2d(n, conv)
    b = 1.0 + np.sin(0.37 * np.arange(n * n))
    counts = row_blocks(n * n, empty_rank)
    start, ip, c, v = local_system(a, counts)
    with PPESolver(COMM, config, list(args)) as s:
        x, its = s.solve(start, n * n, ip, c, v, b[start:start + counts[COMM.rank]],
                         np.zeros(counts[COMM.rank]), 0, 0)
        types = (s.ksp_type, s.pc_type)
    assert x.shape == (counts[COMM.rank],)
    err = rel_err(gathered(x), spl.spsolve(a.tocsc(), b))
    assert err < 1e-8, f"error {err:.2e} with {types}"
    assert len(set(COMM.allgather(its))) == 1 and its > 0


@pytest.fixture(autouse=True)
def clean_options():
    """Leave the global PETSc options database as the test found it (on every rank)."""
    opts = PETSc.Options()
    before = opts.getAll()
    yield
    clear_defaults()
    for key, value in opts.getAll().items():
        if key not in before:
            opts.delValue(key)
        elif before[key] != value:
            opts.setValue(key, before[key])


@pytest.mark.parametrize("n,empty_rank", [(24, False), (24, True), (3, False), (2, True)])
def test_matches_serial_solution(n, empty_rank):
    collective(lambda: solve_and_compare(n, cfg(), empty_rank=empty_rank))


@pytest.mark.parametrize("ksp,pc", [("gmres", "hypre"), ("gmres", "bjacobi"), ("cg", "gamg")])
def test_other_solvers_from_command_line(ksp, pc):
    try:
        PETSc.PC().create(comm=MPI.COMM_SELF).setType(pc)
    except PETSc.Error:
        pytest.skip(f"PC {pc} not in this PETSc build")      # same build on every rank
    args = ["-ppe_ksp_type", ksp, "-ppe_pc_type", pc]
    conv = 0.0 if ksp == "cg" else 0.3                       # CG needs a symmetric matrix
    collective(lambda: solve_and_compare(20, cfg(), args=args, empty_rank=True, conv=conv))


def test_monitor_and_view_options_work():
    collective(lambda: solve_and_compare(8, cfg(), args=["-ppe_ksp_monitor", "-ppe_ksp_view"]))


def _reuse_and_migrate() -> None:
    """Values change (matrix kept), then rows move between ranks (new matrix and KSP)."""
    n = 20
    a = poisson2d(n)
    a2 = poisson2d(n, conv=0.9)                              # same pattern, other values
    b = 1.0 + np.cos(0.21 * np.arange(n * n))
    with PPESolver(COMM, cfg(), []) as s:
        for step, (mat, empty) in enumerate([(a, False), (a2, False), (a2, True)]):
            counts = row_blocks(n * n, empty)
            start, ip, c, v = local_system(mat, counts)
            x, _ = s.solve(start, n * n, ip, c, v, b[start:start + counts[COMM.rank]],
                           None, int(empty), step)
            assert rel_err(gathered(x), spl.spsolve(mat.tocsc(), b)) < 1e-8
        assert (s.n_builds, s.n_value_updates) == (2, 1)
        assert s.n_ksp_created == (2 if COMM.size > 1 else 1)   # rows moved: new sizes


def test_pattern_reuse_and_migration():
    collective(_reuse_and_migrate)


def _diverges() -> None:
    n = 12
    counts = row_blocks(n * n, True)
    start, ip, c, v = local_system(poisson2d(n), counts)
    with PPESolver(COMM, cfg(pc_type="jacobi", rtol=1e-14, max_it=2), []) as s:
        with pytest.raises(UnstableRun) as err:
            s.solve(start, n * n, ip, c, v, np.ones(counts[COMM.rank]), None, 0, 42)
    msg = str(err.value)
    assert "step 42" in msg and "DIVERGED_MAX_IT after 2 iterations" in msg
    assert len(set(COMM.allgather(msg))) == 1                # every rank says the same


def test_divergence_raises_on_every_rank():
    collective(_diverges)


def test_same_pattern_version_with_other_structure_on_one_rank():
    """Only the last rank's structure changes; all ranks must rebuild together."""
    def body() -> None:
        n = 12
        a = poisson2d(n)
        extra = a + 0.1 * sp.eye(n * n, k=5, format="csr")
        counts = row_blocks(n * n, False)
        with PPESolver(COMM, cfg(), []) as s:
            for step, mat in enumerate([a, extra]):
                mine = mat if COMM.rank == COMM.size - 1 else a
                start, ip, c, v = local_system(mine.tocsr(), counts)
                x, _ = s.solve(start, n * n, ip, c, v, np.ones(counts[COMM.rank]),
                               None, 0, step)
            assert s.n_builds == 2
        rows = [extra if r == COMM.size - 1 else a for r in range(COMM.size)]
        starts = np.concatenate(([0], np.cumsum(counts)))
        full = sp.vstack([rows[r][starts[r]:starts[r + 1]] for r in range(COMM.size)])
        assert rel_err(gathered(x), spl.spsolve(full.tocsc(), np.ones(n * n))) < 1e-8
    collective(body)
