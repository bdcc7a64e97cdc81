"""The shared numerics: lattice moments, the Bonet–Lok correction the step uses, unit vectors,
scatter sums and the small-matrix inverse."""
import numpy as np
import pytest

from cisph_par.kernels import get_kernel
from cisph_par.neighbors import build_pairs
from cisph_par.physics import make_geom
from cisph_par.physics.numerics import correction_matrix, inv_small, scatter_sum, unit
from cisph_par.physics.pressure import corrected_gradient
from cisph_par.scene import lattice_constants


def test_wendland_lattice_moments():
    """The moment m = -(1/d) sum V r W' of Wendland C2 at h = 1.3 dx: 0.974 (2D square), 0.979
    (3D cubic); it tends to 1 as h/dx grows."""
    k2, k3 = get_kernel("wendland_c2", 2), get_kernel("wendland_c2", 3)
    assert lattice_constants(k2, 1.3, 1.0, 2, "square")["moment"] == pytest.approx(0.974, abs=5e-4)
    assert lattice_constants(k3, 1.3, 1.0, 3, "square")["moment"] == pytest.approx(0.979, abs=5e-4)
    assert abs(lattice_constants(k2, 1.5, 1.0, 2, "square")["moment"] - 1) < 3e-3


@pytest.mark.parametrize("dim", [2, 3])
def test_corrected_gradient_exact_for_a_linear_field_on_a_disordered_set(dim):
    rng = np.random.default_rng(dim)
    dx, side = 0.1, (10 if dim == 2 else 6)
    g1 = np.arange(side) * dx
    x = np.stack(np.meshgrid(*([g1] * dim), indexing="ij"), -1).reshape(-1, dim)
    x += rng.uniform(-0.2, 0.2, x.shape) * dx
    n = len(x)
    k, h = get_kernel("wendland_c2", dim), 1.3 * dx
    pairs = build_pairs(x, n, k.support * h)
    g = make_geom(pairs.i.astype(np.int64), pairs.j.astype(np.int64), x, k, h, n)
    c = np.array([1.5, -0.4, 0.9])[:dim]
    p = x @ c - 3.0
    vol = np.full(n, dx ** dim)
    rows = np.ones(n, bool)
    grad = corrected_gradient(g, p, p[g.j], vol, rows)
    np.testing.assert_allclose(grad, np.broadcast_to(c, (n, dim)), atol=1e-9)
    # without the matrix, the plain sum is far off at the box's edges
    plain = scatter_sum(g.i, ((p[g.j] - p[g.i]) * vol[g.j])[:, None] * g.gradw, n)
    assert np.abs(plain - c).max() > 0.1
    M = correction_matrix(g.i, g.rij, vol[g.j][:, None] * g.gradw, n)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2))


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_inverse_and_unit(dim):
    rng = np.random.default_rng(7)
    A = rng.normal(size=(20, dim, dim)) + 3 * np.eye(dim)
    np.testing.assert_allclose(inv_small(A), np.linalg.inv(A), rtol=1e-10, atol=1e-12)
    v = rng.normal(size=(5, dim))
    v[0] = 0.0
    u, ok = unit(v)
    assert not ok[0] and np.all(u[0] == 0) and ok[1:].all()
    np.testing.assert_allclose(np.linalg.norm(u[1:], axis=1), 1.0)
    _, ok = unit(v, floor=np.inf)
    assert not ok.any()


def test_scatter_sum_matches_a_loop():
    rng = np.random.default_rng(3)
    i = rng.integers(0, 6, 50)
    vals = rng.normal(size=(50, 2))
    want = np.zeros((7, 2))
    for p in range(50):
        want[i[p]] += vals[p]
    np.testing.assert_allclose(scatter_sum(i, vals, 7), want)
    np.testing.assert_allclose(scatter_sum(i, vals[:, 0], 7), want[:, 0])
