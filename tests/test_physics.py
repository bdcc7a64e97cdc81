"""Physics terms on lattices: what must vanish vanishes, signs and magnitudes are right."""
import numpy as np
import pytest

from cisph_par import GAS, LIQUID, WALL
from cisph_par.integrator import lattice_constants
from cisph_par.kernels import get_kernel
from cisph_par.neighbors import build_pairs
from cisph_par.physics import make_geom
from cisph_par.physics.gas import gas_density
from cisph_par.physics.ppe_rows import assemble_rows
from cisph_par.physics.pressure import pressure_accel
from cisph_par.physics.viscosity import pair_viscosity, viscous_accel
from cisph_par.scene import lattice

DX, H = 0.1, 0.13
K = get_kernel("wendland_c2", 2)


def block(n=14, kind="square", phase_of=lambda x: np.full(len(x), LIQUID, np.int8)):
    x = lattice([0, 0], [n * DX, n * DX], DX, kind)
    centre = np.all(np.abs(x - n * DX / 2) < 0.3, axis=1)
    order = np.argsort(~centre, kind="stable")          # interior rows first: full support
    x = x[order]
    nq = int(centre.sum())
    pairs = build_pairs(x, nq, K.support * H)
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    phase = phase_of(x)
    return x, nq, make_geom(i, j, x, K, H, nq, phase[i], phase[j]), phase


def test_viscosity_vanishes_on_linear_velocity_and_damps_noise():
    x, nq, g, phase = block()
    vol = np.full(len(x), DX * DX)
    m = lattice_constants(K, H, DX, 2, "square")["moment"]
    nu = pair_viscosity(g.phi, g.phj, {LIQUID: (0.01, (LIQUID,))})
    v = x @ np.array([[0.3, -0.2], [0.1, 0.5]]).T + [1.0, 2.0]     # any linear field
    acc = viscous_accel(g, v, vol, nu, m)
    assert np.max(np.abs(acc)) < 1e-10
    rng = np.random.default_rng(0)
    noise = rng.normal(size=v.shape) * 1e-3
    acc = viscous_accel(g, noise, vol, nu, m)
    assert np.sum(acc * noise[:nq]) < 0                             # it dissipates


def test_corrected_gas_density_is_exact_next_to_liquid_and_wall():
    def phases(x):
        ph = np.where(x[:, 1] < 0.7, GAS, LIQUID).astype(np.int8)
        ph[x[:, 1] < 0.45] = WALL
        return ph
    x, nq, g, phase = block(kind="staggered", phase_of=phases)
    lc = lattice_constants(K, H, DX, 2, "staggered")
    rho_g = 2.0
    m = np.where(phase == GAS, rho_g * DX * DX, 1000 * DX * DX)
    vol = np.full(len(x), DX * DX)
    rho = gas_density(g, m, vol, float(K.w(0.0, H)), lc["sigma0"])
    gas = phase[:nq] == GAS
    assert gas.any()
    assert np.max(np.abs(rho[gas] / rho_g - 1)) < 2e-3


def test_ppe_rows_give_linear_pressure_and_exact_force():
    """A rigid liquid between a gas at P_B and a free surface at P_inf: the PPE's solution
    makes the eq. 6 force per unit over-pressure right in the interior."""
    x, nq, g, phase = block()
    vol = np.full(len(x), DX * DX)
    lc = lattice_constants(K, H, DX, 2, "square")
    p = 20.0 + 3.0 * x[:, 1]                      # a linear pressure everywhere
    a = pressure_accel(g, p, np.full(len(x), 1000.0), vol, 20.0, lc["moment"])
    assert np.allclose(a, [0.0, -3.0 / 1000.0], rtol=1e-9, atol=1e-12)
    liq_rows = np.arange(nq)
    row = np.full(len(x), -1)
    row[:nq] = np.arange(nq)
    pairs_liq = np.ones(len(g.i), bool)
    # unknowns: the interior; every other particle a known (Dirichlet) value of the same field
    g.phj = np.where(g.j < nq, LIQUID, GAS).astype(np.int8)
    indptr, cols, vals, rhs = assemble_rows(g, row, vol, np.zeros_like(x), p, 1000.0,
                                            lc["g_full"], 20.0, 1.0, liq_rows, pairs_liq)
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve
    A = sp.csr_matrix((vals, cols, indptr), shape=(nq, nq))
    sol = spsolve(A.tocsc(), rhs)
    assert np.allclose(sol, p[:nq], rtol=1e-10)   # full support: the penalty is zero


def test_density_relaxation_targets_outflow_where_compressed():
    from cisph_par.physics.ppe_rows import density_relaxation, liquid_number_density
    x, nq, g, phase = block()
    w0 = float(K.w(0.0, H))
    s0 = liquid_number_density(g, w0)
    g2 = make_geom(g.i, g.j, x * 0.99, K, H, nq, g.phi, g.phj)     # compressed by 1%
    s1 = liquid_number_density(g2, w0)
    target = density_relaxation(s1, s0, 2.0)
    assert np.all(target[:nq] > 0)
    # about (2 % density excess) / tau
    assert np.allclose(target[:nq], (1 / 0.99 ** 2 - 1) / 2.0, rtol=0.1)
    assert np.allclose(density_relaxation(s0, s0, 2.0), 0.0)


def test_the_projection_keeps_a_share_of_the_old_divergence():
    """With ``memory = (u^n, beta)`` the source is ``div(u*) - beta div(u^n)`` and the target
    ``(1 - beta)`` of itself: ``beta = 1 - dt/tau_d``, 0 once ``dt >= tau_d``; a row next to
    a wall keeps none."""
    from cisph_par.physics.ppe_rows import divergence_memory, memory_rows
    assert divergence_memory(0.01, 0.1) == pytest.approx(0.9)
    assert divergence_memory(0.2, 0.1) == 0.0 and divergence_memory(0.01, 0.0) == 0.0
    x, nq, g, phase = block()
    n = len(x)
    rng = np.random.default_rng(3)
    ustar, v = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    vol = np.full(n, DX * DX)
    rows = np.arange(nq)
    pl = np.flatnonzero(g.i < nq)
    target = rng.normal(size=nq)
    args = (g, np.arange(n), vol)
    tail = (np.zeros(n), 1000.0, 1.0, 0.0, 0.01, rows, pl)
    beta = memory_rows(g, pl, rows, 0.9)
    assert np.all(beta == 0.9)                          # no walls in the block
    kept = assemble_rows(*args, ustar, *tail, target, memory=(v, beta))[3]
    plain = assemble_rows(*args, ustar - 0.9 * v, *tail, 0.1 * target)[3]
    assert np.allclose(kept, plain, rtol=1e-12, atol=1e-9)
    walled = make_geom(g.i, g.j, x, K, H, nq, g.phi, np.where(g.j == g.j[pl[0]], WALL, g.phj))
    assert memory_rows(walled, pl, rows, 0.9)[g.i[pl[0]]] == 0.0


def test_the_corrected_divergence_is_exact_for_linear_flow_where_the_gas_cuts_the_support():
    """``divergence_correction``: the liquid-only sum times ``m M_a^{-1}`` reads a linear
    velocity field's divergence (times the lattice moment ``m``, as the plain sum does on a
    full lattice) in every liquid row, those next to the gas included,
    where the plain sum reads a divergence-free shear-strain flow as divergent; on a full
    support the matrix is the identity (the bulk's plain sum is kept)."""
    from cisph_par.physics.ppe_rows import divergence_correction, projection_source
    x, nq, g, phase = block(phase_of=lambda x: np.where(x[:, 1] < 0.7, GAS, LIQUID).astype(np.int8))
    vol = np.full(len(x), DX * DX)
    m = lattice_constants(K, H, DX, 2, "square")["moment"]
    rows = np.flatnonzero(phase[:nq] == LIQUID)
    pl = np.flatnonzero((g.i < nq) & (g.phi == LIQUID))
    corr = divergence_correction(g, vol, pl, rows, m)
    cut = np.bincount(g.i[pl][g.phj[pl] == GAS], minlength=nq)[rows] > 0
    assert cut.any() and (~cut).any()
    assert np.allclose(corr[rows[~cut]], np.eye(2), atol=1e-9)     # full supports: the plain sum
    strain = x @ np.array([[0.3, 0.1], [0.2, -0.3]]).T + [1.0, 2.0]     # div = 0
    plain = projection_source(g, vol, strain, rows, pl)
    exact = projection_source(g, vol, strain, rows, pl, corrected=corr)
    assert np.max(np.abs(plain[cut])) > 0.05                        # the false divergence
    assert np.max(np.abs(exact)) < 1e-9
    swell = 0.5 * x                          # div = 1, read as m (the plain sum's bulk value)
    assert np.allclose(projection_source(g, vol, swell, rows, pl, corrected=corr), m)
    # a lone row of liquid (no liquid across it): the plain sum, not a blown-up inverse
    y0 = x[rows[0], 1]
    thin = np.flatnonzero(np.abs(x[:, 1] - y0) > 0.01)
    ph = phase.copy()
    ph[thin] = GAS
    g1 = make_geom(g.i, g.j, x, K, H, nq, ph[g.i], ph[g.j])
    rows1 = np.flatnonzero(ph[:nq] == LIQUID)
    pl1 = np.flatnonzero((g1.i < nq) & (g1.phi == LIQUID))
    assert len(rows1) and np.allclose(divergence_correction(g1, vol, pl1, rows1, m)[rows1],
                                      np.eye(2))
