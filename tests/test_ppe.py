"""Serial checks of the PPE solver (cisph_par.ppe) and the PETSc options (petsc_options).

Each test builds a finite-difference Poisson matrix as CSR, solves it with the PPESolver and
compares with scipy's direct solve. The PETSc options database is process-wide, so a fixture
removes whatever a test put there.
"""
from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

MPI = pytest.importorskip("mpi4py.MPI")
pytest.importorskip("petsc4py")

from cisph_par.errors import InputError, UnstableRun  # noqa: E402
from cisph_par.petsc_options import clear_defaults, init_petsc, set_default  # noqa: E402
from cisph_par.ppe import PPESolver, diag_offdiag_counts, reason_name  # noqa: E402

COMM = MPI.COMM_SELF
PETSc = init_petsc([], MPI.COMM_WORLD)
SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")


def cfg(**kw):
    """A solver config like cisph_par.config.Solver, with overrides."""
    base = dict(ksp_type="bcgs", pc_type="gamg", rtol=1e-12, atol=1e-50, max_it=1000)
    base.update(kw)
    return SimpleNamespace(**base)


def poisson(n: int, dim: int = 2, conv: float = 0.0) -> sp.csr_matrix:
    """Dirichlet 3/5-point Laplacian on n (x n) points; ``conv`` adds an upwind
    convection term in x, which makes the rows nonsymmetric."""
    e = np.ones(n)
    t = sp.diags([-e[:-1], 2 * e, -e[:-1]], [-1, 0, 1])
    u = sp.diags([-e[:-1], e], [-1, 0])
    if dim == 1:
        return (t + conv * u).tocsr()
    eye = sp.identity(n)
    return (sp.kron(eye, t) + sp.kron(t, eye) + conv * sp.kron(eye, u)).tocsr()


def shuffled(a: sp.csr_matrix, seed: int = 0):
    """The CSR arrays of ``a`` with the columns of each row in a random order."""
    rng = np.random.default_rng(seed)
    rows = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
    order = np.lexsort((rng.random(a.nnz), rows))
    return a.indptr.copy(), a.indices[order].copy(), a.data[order].copy()


def rhs_for(n_rows: int) -> np.ndarray:
    """A smooth, non-trivial right-hand side."""
    return 1.0 + np.sin(0.37 * np.arange(n_rows))


def solve_once(a, b, config, args=(), x0=None, step=0):
    """One solve on a fresh solver; returns (x, iterations, solver types)."""
    with PPESolver(COMM, config, list(args)) as s:
        ip, c, v = shuffled(a)
        x, its = s.solve(0, a.shape[0], ip, c, v, b, x0, 0, step)
        return x, its, (s.ksp_type, s.pc_type)


def rel_err(x, ref) -> float:
    return float(np.abs(x - ref).max() / np.abs(ref).max())


@pytest.fixture(autouse=True)
def clean_options():
    """Leave the global PETSc options database as the test found it."""
    opts = PETSc.Options()
    before = opts.getAll()
    yield
    clear_defaults()
    for key, value in opts.getAll().items():
        if key not in before:
            opts.delValue(key)
        elif before[key] != value:
            opts.setValue(key, before[key])


@pytest.mark.parametrize("dim,n,conv", [(1, 200, 0.0), (2, 24, 0.0), (2, 24, 0.8)])
def test_matches_scipy(dim, n, conv):
    a = poisson(n, dim, conv)
    b = rhs_for(a.shape[0])
    x, its, _ = solve_once(a, b, cfg())
    assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9
    assert 0 < its < 200


def test_repeated_entries_are_summed():
    a = poisson(16, 2, 0.5)
    b = rhs_for(a.shape[0])
    ip, c, v = a.indptr, a.indices, a.data
    # Every entry split in two halves, adjacent in the row: the same matrix.
    ip2, c2, v2 = 2 * ip, np.repeat(c, 2), np.repeat(0.5 * v, 2)
    with PPESolver(COMM, cfg(), []) as s:
        x, _ = s.solve(0, a.shape[0], ip2, c2, v2, b, None, 0, 0)
    assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9


def test_a_decreasing_indptr_is_refused_and_the_callers_csr_is_left_as_given():
    a = poisson(8, 2, 0.5)
    b = rhs_for(a.shape[0])
    ip, c, v = shuffled(a, seed=5)
    c0, v0 = c.copy(), v.copy()
    with PPESolver(COMM, cfg(), []) as s:
        x, _ = s.solve(0, a.shape[0], ip, c, v, b, None, 0, 0)
        assert np.array_equal(c, c0) and np.array_equal(v, v0)     # sorted on a copy
        bad = ip.copy()
        bad[2], bad[3] = bad[3], bad[2]
        with pytest.raises(ValueError, match="without decreasing"):
            s.solve(0, a.shape[0], bad, c, v, b, None, 1, 1)
    assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9


def test_long_rows_go_in_column_order_and_their_updates_keep_the_matrix():
    """Rows longer than SORTED_ROWS_FROM (3D's) are handed to PETSc in column order, the
    order kept for the value updates: a shuffled wide-band matrix solves as scipy does, and
    new values on the same pattern update the matrix instead of rebuilding it."""
    from cisph_par.ppe import SORTED_ROWS_FROM

    n, band = 200, SORTED_ROWS_FROM // 2 + 5
    offsets = range(-band, band + 1)
    a = sp.diags([np.full(n - abs(k), -1.0 if k else 2.0 * band + 1.5) for k in offsets],
                 list(offsets), format="csr")
    assert a.nnz > SORTED_ROWS_FROM * n
    b = rhs_for(n)
    ip, c, v = shuffled(a, seed=2)
    with PPESolver(COMM, cfg(), []) as s:
        x1, _ = s.solve(0, n, ip, c, v, b, None, 7, 0)
        x2, _ = s.solve(0, n, ip, c, 2.0 * v, b, None, 7, 1)
        assert (s.n_builds, s.n_value_updates) == (1, 1)
    ref = spl.spsolve(a.tocsc(), b)
    assert rel_err(x1, ref) < 1e-9 and rel_err(x2, 0.5 * ref) < 1e-9


def test_pattern_reuse_equals_rebuild():
    a = poisson(20, 2, 0.3)
    n = a.shape[0]
    b = rhs_for(n)
    ip, c, v = shuffled(a, seed=3)
    v2 = v * (1.0 + 0.2 * np.cos(np.arange(v.size)))     # new values, same pattern
    with PPESolver(COMM, cfg(), []) as s:
        x1, _ = s.solve(0, n, ip, c, v, b, None, 7, 1)
        mat = s.mat
        x2, _ = s.solve(0, n, ip, c, v2, b, x1, 7, 2)
        assert s.mat is mat and (s.n_builds, s.n_value_updates) == (1, 1)
        s.solve(0, n, ip, c, v2, b, x2, 8, 3)             # new version: a new matrix
        assert s.n_builds == 2
    with PPESolver(COMM, cfg(), []) as fresh:
        x_ref, _ = fresh.solve(0, n, ip, c, v2, b, None, 0, 2)
    assert rel_err(x2, x_ref) < 1e-9
    assert rel_err(x2, spl.spsolve(sp.csr_matrix((v2, c, ip), shape=(n, n)).tocsc(), b)) < 1e-9


def test_same_version_with_other_structure_rebuilds():
    a, a2 = poisson(12), poisson(12, 2, 0.5)               # conv adds no entries...
    c = poisson(12) + sp.eye(144, k=3)                      # ...this one does
    b = rhs_for(144)
    with PPESolver(COMM, cfg(), []) as s:
        s.solve(0, 144, a.indptr, a.indices, a.data, b, None, 0, 0)
        s.solve(0, 144, a2.indptr, a2.indices, a2.data, b, None, 0, 1)
        assert s.n_builds == 1
        c = c.tocsr()
        x, _ = s.solve(0, 144, c.indptr, c.indices, c.data, b, None, 0, 2)
        assert s.n_builds == 2
    assert rel_err(x, spl.spsolve(c.tocsc(), b)) < 1e-9


def test_initial_guess_is_used():
    a = poisson(20)
    b = rhs_for(a.shape[0])
    exact = spl.spsolve(a.tocsc(), b)
    _, its, _ = solve_once(a, b, cfg(rtol=1e-8), x0=exact)
    assert its == 0


@pytest.mark.parametrize("config,name", [
    (cfg(pc_type="jacobi", rtol=1e-14, max_it=1), "DIVERGED_MAX_IT after 1 iterations"),
    (cfg(ksp_type="preonly", pc_type="lu"), "DIVERGED_PCSETUP_FAILED"),
])
def test_divergence_raises_unstable_run(config, name):
    a = poisson(10)
    if config.pc_type == "lu":                              # singular: rows sum to zero
        a = (a - sp.diags(np.asarray(a.sum(axis=1)).ravel())).tocsr()
    with pytest.raises(UnstableRun) as err:
        solve_once(a, rhs_for(a.shape[0]), config, step=17)
    msg = str(err.value)
    assert "step 17" in msg and name in msg and "\n" not in msg
    assert err.value.exit_code == 3


def test_nan_rhs_raises():
    b = rhs_for(100)
    b[5] = np.nan
    with pytest.raises(UnstableRun, match="DIVERGED_NANORINF"):
        solve_once(poisson(10), b, cfg())


def test_command_line_beats_config():
    a = poisson(12)
    b = rhs_for(a.shape[0])
    x, _, types = solve_once(a, b, cfg(ksp_type="bcgs", pc_type="jacobi"),
                             args=["-ppe_ksp_type", "gmres"])
    assert types == ("gmres", "jacobi")
    assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9
    PETSc.Options().delValue("ppe_ksp_type")
    _, _, types = solve_once(a, b, cfg(ksp_type="cg", pc_type="jacobi"))
    assert types == ("cg", "jacobi")


def test_set_default_respects_user_and_replaces_own():
    opts = PETSc.Options()
    assert set_default("tst_", "ksp_type", "bcgs")
    assert set_default("tst_", "ksp_type", "cg")            # ours: may be replaced
    assert opts.getString("tst_ksp_type") == "cg"
    opts.setValue("tst_pc_type", "sor")                       # the user's
    assert not set_default("tst_", "pc_type", "gamg")
    assert opts.getString("tst_pc_type") == "sor"
    init_petsc(["-tst_ksp_rtol", "1e-3"], COMM)               # late command line
    assert not set_default("tst_", "ksp_rtol", 1e-8)
    assert opts.getReal("tst_ksp_rtol") == pytest.approx(1e-3)
    clear_defaults("tst_")
    assert not opts.hasName("tst_ksp_type") and opts.hasName("tst_pc_type")


def test_bad_option_is_input_error():
    with pytest.raises(InputError, match="nosuchpc"):
        PPESolver(COMM, cfg(), ["-ppe_pc_type", "nosuchpc"])


def test_reuse_preconditioner_still_solves():
    a = poisson(16)
    n = a.shape[0]
    b = rhs_for(n)
    c = (a + 0.1 * sp.eye(n, k=3)).tocsr()                 # same size, new pattern
    with PPESolver(COMM, cfg(), []) as s:
        s.reuse_preconditioner(True)
        assert s.reusing_preconditioner
        s.solve(0, n, a.indptr, a.indices, a.data, b, None, 0, 0)
        x, _ = s.solve(0, n, a.indptr, a.indices, 1.3 * a.data, b, None, 0, 1)
        y, _ = s.solve(0, n, c.indptr, c.indices, c.data, b, None, 1, 2)
        assert (s.n_builds, s.n_ksp_created) == (2, 1)
    assert rel_err(x, spl.spsolve(a.tocsc(), b) / 1.3) < 1e-9
    assert rel_err(y, spl.spsolve(c.tocsc(), b)) < 1e-9


def test_rows_change_between_solves():
    """Particles migrate: the local size changes, the KSP (GAMG) is set up afresh."""
    with PPESolver(COMM, cfg(), []) as s:
        for step, n in enumerate([10, 12, 12, 9]):
            a = poisson(n, 2, 0.3)
            b = rhs_for(n * n)
            x, _ = s.solve(0, n * n, a.indptr, a.indices, a.data, b, None, n, step)
            assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9
        assert (s.n_builds, s.n_value_updates, s.n_ksp_created) == (3, 1, 3)
        assert s.ksp.getInitialGuessNonzero() and s.ksp_type == "bcgs"


def test_helpers():
    assert reason_name(PETSc, -3) == "DIVERGED_MAX_IT"
    assert reason_name(PETSc, 2) == "CONVERGED_RTOL"
    ip = np.array([0, 3, 5, 5])
    cols = np.array([4, 1, 2, 3, 9])
    d, o = diag_offdiag_counts(ip, cols, 2, 3)                # diagonal block: cols 2..4
    assert d.tolist() == [2, 1, 0] and o.tolist() == [1, 1, 0]


@pytest.mark.parametrize("ksp,pc", [("bcgs", "gamg"), ("cg", "gamg"), ("gmres", "hypre"),
                                    ("gmres", "ml"), ("gmres", "bjacobi"), ("cg", "sor")])
def test_preconditioners(ksp, pc):
    try:
        PETSc.PC().create(comm=COMM).setType(pc)
    except PETSc.Error:
        pytest.skip(f"PC {pc} not in this PETSc build")
    a = poisson(20)
    b = rhs_for(a.shape[0])
    x, _, types = solve_once(a, b, cfg(ksp_type=ksp, pc_type=pc))
    assert types == (ksp, pc)
    assert rel_err(x, spl.spsolve(a.tocsc(), b)) < 1e-9


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", code, *args], env=env, text=True,
                          capture_output=True, timeout=60)


def test_import_does_not_start_petsc():
    res = _python("import sys, cisph_par, cisph_par.ppe, cisph_par.petsc_options\n"
                  "assert 'petsc4py.PETSc' not in sys.modules, 'PETSc imported'")
    assert res.returncode == 0, res.stderr


def test_log_view_and_monitor_reach_petsc():
    code = ("import sys, numpy as np\n"
            "from types import SimpleNamespace as N\n"
            "from mpi4py import MPI\n"
            "from cisph_par.ppe import PPESolver\n"
            "s = PPESolver(MPI.COMM_WORLD, N(ksp_type='cg', pc_type='jacobi', rtol=1e-8,"
            " atol=None, max_it=None), sys.argv[1:])\n"
            "ip, c, v = np.arange(5), np.arange(4), np.full(4, 2.0)\n"
            "print(s.solve(0, 4, ip, c, v, np.ones(4), None, 0, 0)[0])\n"
            "s.close()\n")
    res = _python(code, "-ppe_ksp_monitor", "-ppe_ksp_view", "-log_view")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "KSP Residual norm" in out and "KSP Object: (ppe_)" in out
    assert "Performance Summary" in out and "[0.5 0.5 0.5 0.5]" in out
