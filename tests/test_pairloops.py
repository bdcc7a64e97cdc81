"""The compiled pair loops (``cisph_par.pairloops``) against the sums they stand for, written
out in plain numpy on random pair lists."""
import numpy as np
import pytest

from cisph_par import GAS, LIQUID, WALL
from cisph_par import pairloops as pl
from cisph_par.kernels import get_kernel


def random_pairs(n=60, dim=2, seed=0, reach=0.35):
    """Random points in the unit box and every ordered pair closer than ``reach``, sorted by
    row; phases drawn at random."""
    rng = np.random.default_rng(seed)
    x = rng.random((n, dim))
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    i, j = np.nonzero((d < reach) & (d > 0))
    phase = rng.choice([LIQUID, GAS, WALL], size=n, p=[0.5, 0.4, 0.1])
    return rng, x, i.astype(np.int64), j.astype(np.int64), phase


@pytest.mark.parametrize("name,dim", [("wendland_c2", 1), ("wendland_c2", 2), ("wendland_c2", 3),
                                      ("cubic", 2), ("quintic", 2), ("quintic", 3)])
def test_geometry_is_the_kernels_values(name, dim):
    _, x, i, j, _ = random_pairs(dim=dim)
    k, h = get_kernel(name, dim), 0.35 / get_kernel(name, dim).support
    eps2 = (0.01 * h) ** 2
    rij, r, w, gradw, F = pl.geometry(i, j, x, k.shape_id, k.sigma(h), h, eps2)
    r_ref = np.linalg.norm(x[i] - x[j], axis=1)
    dw = k.dwdr(r_ref, h)
    assert np.allclose(rij, x[i] - x[j], rtol=0, atol=1e-15)
    assert np.allclose(r, r_ref, rtol=1e-14)
    assert np.allclose(w, k.w(r_ref, h), rtol=1e-12, atol=1e-14 * k.sigma(h))
    assert np.allclose(gradw, (x[i] - x[j]) * (dw / r_ref)[:, None], rtol=1e-12, atol=1e-12)
    assert np.allclose(F, dw * r_ref / (r_ref ** 2 + eps2), rtol=1e-12, atol=1e-12)
    if dim == 2:
        for a, b in zip(pl.geometry_2d(i, j, x, k.shape_id, k.sigma(h), h, eps2),
                        (rij, r, w, gradw, F)):
            assert np.allclose(a, b, rtol=1e-14, atol=0)


def test_scatters_are_sums_over_each_rows_pairs():
    rng, x, i, j, _ = random_pairs()
    n, P = len(x), len(i)
    c, a, b = rng.normal(size=P), rng.normal(size=(P, 2)), rng.normal(size=(P, 2))
    ref = np.zeros((n, 2))
    np.add.at(ref, i, c[:, None] * a)
    assert np.allclose(pl.scatter_scaled(i, c, a, n), ref)
    ref = np.zeros((n, 2))
    np.add.at(ref, i, a)
    assert np.allclose(pl.scatter_rows(i, a, n), ref)
    ref = np.zeros((n, 2, 2))
    np.add.at(ref, i, a[:, :, None] * b[:, None, :])
    assert np.allclose(pl.scatter_outer(i, a, b, n), ref)


def test_viscous_and_divergence_sums():
    rng, x, i, j, phase = random_pairs(seed=1)
    n, P = len(x), len(i)
    nu, vol, F = rng.random(P) * (rng.random(P) > 0.3), rng.random(n), -rng.random(P)
    v, gradw = rng.normal(size=(n, 2)), rng.normal(size=(P, 2))
    ref = np.zeros((n, 2))
    np.add.at(ref, i, (2 * nu * vol[j] * F)[:, None] * (v[i] - v[j]))
    assert np.allclose(pl.viscous_sum(i, j, nu, vol, F, v, n), ref)
    sel = np.flatnonzero(phase[i] == LIQUID)
    liq = phase[j] == LIQUID
    ref = np.zeros(n)
    np.add.at(ref, i[sel], np.where(liq[sel], -vol[j[sel]] * np.einsum(
        "pk,pk->p", v[i[sel]] - v[j[sel]], gradw[sel]), 0.0))
    assert np.allclose(pl.divergence(sel, i, j, phase[j], LIQUID, vol, gradw, v, n), ref)


def test_carried_shepard_and_phase_share():
    rng, x, i, j, phase = random_pairs(seed=2)
    n, P = len(x), len(i)
    vol, w, p, rho = rng.random(n), rng.random(P), rng.normal(size=n), rng.random(n)
    body = np.array([0.3, -9.8])
    sel = np.flatnonzero(phase[i] == GAS)
    use = phase[j[sel]] == GAS
    num, den = pl.carried_shepard(sel, i, j, use, vol, w, p, rho, x[i] - x[j], body, n)
    s, b = sel[use], j[sel[use]]
    vw = vol[b] * w[s]
    num_ref, den_ref = np.zeros(n), np.zeros(n)
    np.add.at(num_ref, i[s], vw * (p[b] + rho[b] * ((x[i[s]] - x[b]) @ body)))
    np.add.at(den_ref, i[s], vw)
    assert np.allclose(num, num_ref) and np.allclose(den, den_ref)
    part, total = pl.phase_share(sel, i, j, phase[j], LIQUID, vol, w, n)
    vw = vol[j[sel]] * w[sel]
    ref_part, ref_total = np.zeros(n), np.zeros(n)
    np.add.at(ref_total, i[sel], vw)
    np.add.at(ref_part, i[sel], np.where(phase[j[sel]] == LIQUID, vw, 0.0))
    assert np.allclose(part, ref_part) and np.allclose(total, ref_total)


def test_the_interface_rows_deep_average():
    """``deep_gas_average``: rows with more than ``share`` liquid in their kernel sum get the
    Shepard average of their gas neighbours deeper than ``dx/2`` along the liquid's direction."""
    rng, x, i, j, phase = random_pairs(n=80, seed=3)
    n, P = len(x), len(i)
    vol, w, p = rng.random(n), rng.random(P), rng.normal(size=n)
    gradw, rij = rng.normal(size=(P, 2)), x[i] - x[j]
    sel = np.flatnonzero(phase[i] == GAS)
    share, dx = 0.2, 0.05
    done, out = pl.deep_gas_average(sel, i, j, phase[j], LIQUID, GAS, vol, w, gradw, rij, p, p,
                                    np.zeros(2), share, dx, n)
    expect = np.zeros(n, bool)
    for a in np.unique(i[sel]):
        mine = sel[i[sel] == a]
        vw = vol[j[mine]] * w[mine]
        liq = phase[j[mine]] == LIQUID
        if vw[liq].sum() <= share * vw.sum():
            continue
        nrm = (vol[j[mine]][liq][:, None] * gradw[mine][liq]).sum(0)
        nrm = nrm / np.linalg.norm(nrm)
        deep = (phase[j[mine]] == GAS) & (-(rij[mine] @ nrm) < -0.5 * dx)
        if deep.any():
            expect[a] = True
            assert out[a] == pytest.approx(np.sum(vw[deep] * p[j[mine]][deep]) / vw[deep].sum())
    assert np.array_equal(done, expect) and expect.any()


def test_laplacian_rows_csr():
    """The PPE rows' compiled CSR: per liquid row its diagonal slot, then every unknown
    neighbour's coefficient ``2 V_b F_ab / (rho theta)`` in pair order; the known
    neighbours' ``c p_b`` summed apart."""
    rng, x, i, j, phase = random_pairs(seed=4)
    n, P = len(x), len(i)
    F, theta, vol, p = -rng.random(P), 0.5 + rng.random(P), rng.random(n), rng.normal(size=n)
    liq_rows = np.flatnonzero(phase == LIQUID)
    pos = np.full(n, -1, np.int64)
    pos[liq_rows] = np.arange(len(liq_rows))
    row = np.arange(n) + 100
    sel = np.flatnonzero(phase[i] == LIQUID)
    for wall_unknown in (False, True):
        indptr, cols, vals, csum, known, geo = pl.laplacian_rows(
            sel, i, j, phase[j], F, theta, vol, p, pos, row, len(liq_rows), 1000.0, LIQUID,
            WALL, wall_unknown)
        for r, a in enumerate(liq_rows):
            mine = sel[i[sel] == a]
            c = 2 * vol[j[mine]] * F[mine] / 1000.0 / theta[mine]
            unk = (phase[j[mine]] == LIQUID) | (wall_unknown & (phase[j[mine]] == WALL))
            lo, hi = indptr[r], indptr[r + 1]
            assert hi - lo == 1 + unk.sum()
            assert np.array_equal(cols[lo + 1:hi], row[j[mine][unk]])
            assert np.allclose(vals[lo + 1:hi], c[unk])
            assert csum[r] == pytest.approx(c.sum())
            assert known[r] == pytest.approx(np.sum(c[~unk] * p[j[mine][~unk]]))
            assert geo[r] == pytest.approx(np.sum(vol[j[mine]] * np.abs(F[mine])))


@pytest.mark.parametrize("dim", [2, 3])
def test_the_surface_tension_sums(dim):
    """The CSF normal, the curvature's two matrices and its Shepard average over random pairs
    (walls drop out of every sum, only valid rows enter the curvature's)."""
    rng, x, i, j, phase = random_pairs(dim=dim, seed=4)
    n, P = len(x), len(i)
    vol, gradw, rij = rng.random(n), rng.normal(size=(P, dim)), x[i] - x[j]
    c, fluid = (phase == LIQUID).astype(float), phase != WALL
    keep = fluid[i] & fluid[j] & (c[i] != c[j])
    ref = np.zeros((n, dim))
    np.add.at(ref, i[keep], (vol[j] * (c[j] - c[i]))[keep, None] * gradw[keep])
    assert np.allclose(pl.normal_sum(i, j, c, fluid, vol, gradw, n), ref, rtol=1e-13, atol=0)
    ok = fluid & (rng.random(n) > 0.3)
    nhat = rng.normal(size=(n, dim))
    G, M = pl.curvature_sums(i, j, ok, nhat, vol, gradw, rij, n)
    both = ok[i] & ok[j]
    G_ref, M_ref = np.zeros((n, dim, dim)), np.zeros((n, dim, dim))
    dn = (nhat[j] - nhat[i]) * vol[j][:, None]
    np.add.at(G_ref, i[both], dn[both, :, None] * gradw[both, None, :])
    np.add.at(M_ref, i[both], -rij[both, :, None] * (vol[j, None] * gradw)[both, None, :])
    assert np.allclose(G, G_ref, rtol=1e-13, atol=1e-15)
    for k, m in zip(*np.triu_indices(dim)):     # M from its upper triangle, mirrored
        assert np.allclose(M[:, k, m], M_ref[:, k, m], rtol=1e-13, atol=1e-15)
        assert np.array_equal(M[:, m, k], M[:, k, m])
    wk, w, kappa = rng.random(n), rng.random(P), rng.normal(size=n)
    num, den = pl.shepard_sums(i, j, fluid, wk, w, kappa, n)
    f = fluid[i] & fluid[j]
    assert np.allclose(num, np.bincount(i, weights=f * wk[j] * w * kappa[j], minlength=n))
    assert np.allclose(den, np.bincount(i, weights=f * wk[j] * w, minlength=n))


def test_a_steps_pair_arrays_are_freed_without_the_cyclic_collector():
    """Each step's geometry (and its per-phase subsets) is freed by reference counting alone:
    a cycle between them once held every step's pair arrays until Python's cyclic collector
    ran, and a 3D run ran out of memory."""
    import gc
    from mpi4py import MPI
    from cisph_par import config
    from cisph_par.integrator import Simulation
    from cisph_par.physics import PairGeom
    sim = Simulation(config.load("config/planar_rp_1000.toml", []), MPI.COMM_SELF, [])
    gc.collect()
    gc.disable()
    try:
        for _ in range(5):
            sim.step()
        alive = sum(isinstance(o, PairGeom) for o in gc.get_objects())
    finally:
        gc.enable()
    assert alive <= 1
