"""SPH operators: signs and lattice moments pinned on regular lattices, Bonet–Lok exactness."""
import numpy as np
import pytest

from cisph_par import operators as op
from cisph_par.kernels import KERNELS, get_kernel
from cisph_par.neighbors import build_pairs, pair_kernel

NAMES = sorted(KERNELS)
H_FACTORS = (1.0, 1.2, 1.3, 1.5, 2.0)


def lattice(dim, dx, h_factor, support, pad=2, origin=0.37):
    """Square/cubic lattice with ``pad`` interior layers beyond one full support each side."""
    layers = int(np.ceil(support * h_factor))
    side = 2 * layers + pad
    g = origin + np.arange(side) * dx
    x = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
    lo, hi = g[0] + layers * dx, g[-1] - layers * dx
    interior = np.all((x > lo - 1e-9 * dx) & (x < hi + 1e-9 * dx), axis=1)
    return x, interior


def make_case(name, dim, h_factor=1.3, dx=0.1, pad=2):
    k = get_kernel(name, dim)
    h = h_factor * dx
    x, interior = lattice(dim, dx, h_factor, k.support, pad)
    pairs = build_pairs(x, len(x), k.support * h)
    w, dw = pair_kernel(pairs, k, h)
    V = np.full(len(x), dx ** dim)
    return k, h, x, interior, pairs, w, dw, V


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [2, 3])
def test_lattice_gradient_divergence_laplacian(name, dim):
    k, h, x, inn, pairs, w, dw, V = make_case(name, dim)
    n = len(x)
    m = op.lattice_moment(k, h, 0.1, dim)
    c = np.array([0.3, -1.7, 2.2])[:dim]
    g = op.gradient(pairs, dw, x @ c + 5.0, V, n)
    np.testing.assert_allclose(g[inn], np.broadcast_to(m * c, g[inn].shape), rtol=1e-10)
    div = op.divergence(pairs, dw, x, V, n)
    np.testing.assert_allclose(div[inn], dim * m, rtol=1e-10)
    f = (x * x).sum(axis=1)
    lap = op.laplacian(pairs, dw, f, V, n, h)
    m_f = op.lattice_laplacian_moment(k, h, 0.1, dim)
    np.testing.assert_allclose(lap[inn], 2 * dim * m_f, rtol=1e-10)
    # eps = 0 gives exactly the divergence moment; eps = 0.01 h shifts it by ~1e-4 only.
    lap0 = op.laplacian(pairs, dw, f, V, n, h, eps_factor=0.0)
    np.testing.assert_allclose(lap0[inn], 2 * dim * m, rtol=1e-10)
    assert 0 < 1 - m_f / m < 3e-4
    # Vector Laplacian acts per component.
    lap_v = op.laplacian(pairs, dw, np.stack([f, 2 * f], 1), V, n, h)
    np.testing.assert_allclose(lap_v[:, 1], 2 * lap, rtol=1e-12)
    # Full-support F sum of eq. 4: negative, and consistent with the per-pair F.
    F = op.pair_F(pairs, dw, h)
    assert np.all(F <= 0)
    np.testing.assert_allclose(op.kernel_sum(pairs, F * V[pairs.j], n)[inn],
                               op.lattice_F_sum(k, h, 0.1, dim), rtol=1e-10)


def test_wendland_lattice_moments():
    k2, k3 = get_kernel("wendland_c2", 2), get_kernel("wendland_c2", 3)
    assert op.lattice_moment(k2, 1.3, 1.0) == pytest.approx(0.974, abs=5e-4)
    assert op.lattice_moment(k3, 1.3, 1.0) == pytest.approx(0.979, abs=5e-4)
    assert abs(op.lattice_moment(k2, 1.5, 1.0) - 1) < 3e-3
    assert abs(op.lattice_moment(k3, 1.5, 1.0) - 1) < 3e-3
    # Scale free: depends on h/dx only.
    assert op.lattice_moment(k2, 0.013, 0.01) == pytest.approx(op.lattice_moment(k2, 1.3, 1.0),
                                                                rel=1e-12)
    with pytest.raises(ValueError):
        op.lattice_moment(k2, 1.3, 1.0, dim=3)


def test_print_lattice_moment_table():
    rows = ["| kernel | dim | " + " | ".join(f"h={f}dx" for f in H_FACTORS) + " |",
            "|---|---|" + "---|" * len(H_FACTORS)]
    table = {}
    for dim in (2, 3):
        for name in NAMES:
            k = get_kernel(name, dim)
            ms = [op.lattice_moment(k, f, 1.0) for f in H_FACTORS]
            table[name, dim] = ms
            rows.append(f"| {name} | {dim} | " + " | ".join(f"{m:.4f}" for m in ms) + " |")
    print("\nLattice moment m = -(1/d) sum_b V_b r W'(r)\n" + "\n".join(rows))
    assert table["wendland_c2", 2][2] == pytest.approx(0.974, abs=5e-4)
    assert table["wendland_c2", 3][2] == pytest.approx(0.979, abs=5e-4)
    assert all(abs(m - 1) < 0.05 for ms in table.values() for m in ms)


def jittered_box(dim, n_side, dx, seed):
    """Perturbed lattice filling a box: boundary particles have truncated support."""
    rng = np.random.default_rng(seed)
    x, _ = lattice(dim, dx, 0.0, 0.0, pad=n_side, origin=0.0)
    return x + rng.uniform(-0.2, 0.2, x.shape) * dx


@pytest.mark.parametrize("dim", [2, 3])
def test_bonet_lok_exact_for_linear_fields(dim):
    dx = 0.1
    x = jittered_box(dim, 12 if dim == 2 else 8, dx, seed=dim)
    n = len(x)
    k = get_kernel("wendland_c2", dim)
    h = 1.3 * dx
    pairs = build_pairs(x, n, k.support * h)
    _, dw = pair_kernel(pairs, k, h)
    V = np.full(n, dx ** dim)
    L, valid = op.correction_matrices(pairs, dw, V, n, return_valid=True)
    assert valid.all(), "every particle of a filled box, corners included, is correctable"
    c = np.array([1.5, -0.4, 0.9])[:dim]
    f = x @ c - 3.0
    np.testing.assert_allclose(op.gradient(pairs, dw, f, V, n, L), np.broadcast_to(c, (n, dim)),
                               rtol=0, atol=1e-10 * np.abs(c).max())
    raw = op.gradient(pairs, dw, f, V, n)
    assert np.abs(raw - c).max() > 0.1  # without the correction the boundary is far off
    G = np.arange(dim * dim).reshape(dim, dim) / 3.0 - 1.0
    u = x @ G.T + 0.5
    np.testing.assert_allclose(op.velocity_gradient(pairs, dw, u, V, n, L),
                               np.broadcast_to(G, (n, dim, dim)), rtol=0, atol=1e-10)
    np.testing.assert_allclose(op.divergence(pairs, dw, u, V, n, L), np.trace(G),
                               rtol=0, atol=1e-10)
    # Uncorrected divergence equals the trace of the uncorrected velocity gradient.
    np.testing.assert_allclose(op.divergence(pairs, dw, u, V, n),
                               np.trace(op.velocity_gradient(pairs, dw, u, V, n), axis1=1,
                                        axis2=2), rtol=1e-12, atol=1e-12)


def test_bonet_lok_singular_fallback():
    # Particle 0 alone; particles 1-3 on a line (rank-1 M); particles 4.. a small 2D patch.
    patch = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0)), -1).reshape(-1, 2) * 0.1 + 5
    x = np.concatenate([[[0.0, 0.0]], [[2.0, 2.0], [2.1, 2.0], [2.2, 2.0]], patch])
    n = len(x)
    k = get_kernel("wendland_c2", 2)
    pairs = build_pairs(x, n, 0.26)
    _, dw = pair_kernel(pairs, k, 0.13)
    L, valid = op.correction_matrices(pairs, dw, np.full(n, 0.01), n, return_valid=True)
    assert not valid[:4].any() and valid[4:].all()
    np.testing.assert_array_equal(L[:4], np.broadcast_to(np.eye(2), (4, 2, 2)))
    assert np.all(np.isfinite(L))


def test_symmetric_gradient_and_momentum_conservation():
    k, h, x, inn, pairs, w, dw, V = make_case("wendland_c2", 2)
    n = len(x)
    rho = np.full(n, 1000.0)
    mass = rho * V
    c = np.array([2.0, -3.0])
    p = x @ c + 50.0
    G = op.gradient_symmetric(pairs, dw, p, rho, mass, n)
    m = op.lattice_moment(k, h, 0.1)
    np.testing.assert_allclose(G[inn], np.broadcast_to(m * c / 1000.0, G[inn].shape), rtol=1e-10)
    # Random, non-uniform data: sum_a m_a G_a = 0 (pairwise antisymmetric force).
    rng = np.random.default_rng(8)
    xr = rng.random((300, 2))
    pr = build_pairs(xr, 300, 0.15)
    _, dwr = pair_kernel(pr, k, 0.075)
    rr, mr, ppr = rng.uniform(1, 2, 300), rng.uniform(1, 2, 300), rng.uniform(0, 5, 300)
    Gr = op.gradient_symmetric(pr, dwr, ppr, rr, mr, 300)
    assert np.abs((mr[:, None] * Gr).sum(axis=0)).max() < 1e-12 * np.abs(mr[:, None] * Gr).sum()


def test_number_density_kernel_sum_and_masks():
    k, h, x, inn, pairs, w, dw, V = make_case("wendland_c2", 2)
    n = len(x)
    w0 = float(k.w(0.0, h))
    sigma = op.number_density(pairs, w, n, w0)
    r = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.testing.assert_allclose(sigma, k.w(r, h).sum(axis=1), rtol=1e-12)
    assert sigma[inn] * 0.01 == pytest.approx(1.0105, abs=1e-4)  # ~1/V inside (1.05% high)
    np.testing.assert_allclose(op.number_density(pairs, w, n, w0, sel=np.zeros(len(w), bool)), w0)
    vals = np.stack([w, 2 * w], 1)
    np.testing.assert_allclose(op.kernel_sum(pairs, vals, n)[:, 1], 2 * (sigma - w0), rtol=1e-12)
    # A mask gives the same as the operator on the selected sub-list.
    sel = op.neighbour_mask(pairs, np.arange(n) % 3 != 0)
    np.testing.assert_array_equal(sel, pairs.j % 3 != 0)
    sp = pairs.select(sel)
    f = np.sin(x[:, 0] * 7) + x[:, 1]
    for fn, args in [(op.gradient, (f, V, n)), (op.divergence, (x, V, n)),
                     (op.laplacian, (f, V, n, h)), (op.correction_matrices, (V, n)),
                     (op.velocity_gradient, (x, V, n))]:
        np.testing.assert_allclose(fn(pairs, dw, *args, sel=sel), fn(sp, dw[sel], *args),
                                   rtol=1e-12, atol=1e-12)


def test_ghost_rows_and_empty_pairs():
    # Owned = interior particles (first rows); the rest are ghosts: same sums as all-owned.
    k, h, x, inn, pairs, w, dw, V = make_case("quintic", 2, pad=3)
    order = np.concatenate([np.flatnonzero(inn), np.flatnonzero(~inn)])
    xo, nq = x[order], int(inn.sum())
    po = build_pairs(xo, nq, k.support * h)
    _, dwo = pair_kernel(po, k, h)
    f = (x * x).sum(axis=1)
    np.testing.assert_allclose(op.laplacian(po, dwo, f[order], V, nq, h),
                               op.laplacian(pairs, dw, f, V, len(x), h)[inn], rtol=1e-12)
    np.testing.assert_allclose(op.divergence(po, dwo, xo, V, nq),
                               op.divergence(pairs, dw, x, V, len(x))[inn], rtol=1e-12)
    e = build_pairs(np.zeros((3, 2)) + [[0, 0], [5, 0], [0, 5]], 3, 1.0)
    ew = np.zeros(0)
    assert op.gradient(e, ew, np.ones(3), np.ones(3), 3).shape == (3, 2)
    assert op.divergence(e, ew, np.ones((3, 2)), np.ones(3), 3).tolist() == [0.0] * 3
    L = op.correction_matrices(e, ew, np.ones(3), 3)
    np.testing.assert_array_equal(L, np.broadcast_to(np.eye(2), (3, 2, 2)))


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_small_matrix_helpers(dim):
    rng = np.random.default_rng(9)
    A = rng.normal(size=(500, dim, dim))
    M = A @ A.transpose(0, 2, 1) + 1e-3 * np.eye(dim)
    M[:5] = np.eye(dim) * 0.7  # repeated eigenvalues (the p = 0 branch in 3D)
    np.testing.assert_allclose(op._min_eig_sym(M), np.linalg.eigvalsh(M)[:, 0], atol=1e-9)
    np.testing.assert_allclose(op._inv_small(M) @ M, np.broadcast_to(np.eye(dim), M.shape),
                               atol=1e-8)
