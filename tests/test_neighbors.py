"""Cell-list neighbour pairs against brute force (scipy cKDTree)."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

import cisph_par.neighbors as nb
from cisph_par.kernels import get_kernel
from cisph_par.neighbors import Pairs, build_pairs, pair_kernel


def reference(x, n_query, rc, lower=None, length=None):
    """Sorted (i, j) of all ordered pairs with i < n_query, |x_i - x_j| < rc (min image)."""
    if length is None:
        tree = cKDTree(x)
    else:
        # cKDTree wants data in [0, L) for a periodic box; <= rc vs < rc is measure-zero here.
        tree = cKDTree(np.mod(x - lower, length), boxsize=length)
    p = tree.query_pairs(rc, output_type="ndarray")
    a = np.concatenate([p[:, 0], p[:, 1]])
    b = np.concatenate([p[:, 1], p[:, 0]])
    keep = a < n_query
    a, b = a[keep], b[keep]
    o = np.lexsort((b, a))
    return a[o], b[o]


def check_pairs(pairs: Pairs, x, n_query, rc, lower=None, length=None):
    a, b = reference(x, n_query, rc, lower, length)
    o = np.lexsort((pairs.j, pairs.i))
    np.testing.assert_array_equal(pairs.i[o], a)
    np.testing.assert_array_equal(pairs.j[o], b)
    assert pairs.i.dtype == np.int32 and pairs.j.dtype == np.int32
    assert np.all(np.diff(pairs.i) >= 0), "pairs must be sorted by i"
    assert pairs.n_query == n_query
    d = x[pairs.i] - x[pairs.j]
    if length is not None:
        d -= length * np.rint(d / length)
    np.testing.assert_allclose(pairs.rij, d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pairs.r, np.linalg.norm(d, axis=1), rtol=0, atol=1e-12)
    assert pairs.r.max(initial=0) < rc


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("sub", [1, 2, 3])
def test_random_points_match_brute_force(dim, sub):
    rng = np.random.default_rng(10 + dim + sub)
    n = 1500
    x = rng.random((n, dim)) * [1.0, 0.6, 0.8][:dim] + 0.3
    rc = 0.09 if dim == 2 else 0.16
    pairs = build_pairs(x, 1000, rc, sub=sub)  # 500 ghosts
    check_pairs(pairs, x, 1000, rc)
    assert pairs.n_pairs > 10 * 1000


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("sub", [1, 2])
def test_periodic_matches_brute_force(dim, sub):
    rng = np.random.default_rng(20 + dim)
    lower = np.array([-0.5, 0.25, 1.0])[:dim]
    length = np.array([1.0, 0.7, 0.5])[:dim]
    n = 1200
    # Some particles slightly outside the box: they must be wrapped.
    x = lower + rng.random((n, dim)) * length * 1.04 - 0.02 * length
    rc = 0.1 if dim == 2 else 0.2
    pairs = build_pairs(x, 900, rc, lower, lower + length, periodic=True, sub=sub)
    check_pairs(pairs, x, 900, rc, lower, length)


def test_partially_periodic_and_small_box():
    rng = np.random.default_rng(3)
    lower, upper = np.zeros(2), np.array([0.2, 1.0])  # L_x = 2 rc exactly: smallest legal box
    x = rng.random((600, 2)) * upper
    rc = 0.1
    pairs = build_pairs(x, 600, rc, lower, upper, periodic=[True, False])
    # Reference: periodic in x only (huge box length in y = not periodic).
    ref = build_pairs(x, 600, rc, lower, [0.2, 10.0], periodic=[True, True])
    o, q = np.lexsort((pairs.j, pairs.i)), np.lexsort((ref.j, ref.i))
    np.testing.assert_array_equal(pairs.i[o], ref.i[q])
    np.testing.assert_array_equal(pairs.j[o], ref.j[q])
    check_pairs(ref, x, 600, rc, lower, np.array([0.2, 10.0]))
    d = x[pairs.i] - x[pairs.j]
    d[:, 0] -= 0.2 * np.rint(d[:, 0] / 0.2)
    np.testing.assert_allclose(pairs.rij, d, atol=1e-12)
    with pytest.raises(ValueError, match="2\\*rc"):
        build_pairs(x, 600, 0.11, lower, upper, periodic=[True, False])
    with pytest.raises(ValueError, match="box_lower"):
        build_pairs(x, 600, rc, periodic=True)


def test_lattice_counts_2d():
    # h = 1.3 dx, Wendland: rc = 2.6 dx -> 20 neighbours (|k|^2 in {1, 2, 4, 5}) inside.
    g = np.arange(30) * 0.1
    x = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pairs = build_pairs(x, len(x), 0.26)
    interior = np.all((x > 0.35) & (x < 2.55), axis=1)
    assert np.all(pairs.counts()[interior] == 20)
    check_pairs(pairs, x, len(x), 0.26)


def test_sparse_grid_path():
    # Two clusters a million rc apart: the dense cell table would be huge, binary search used.
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.random((300, 3)), rng.random((300, 3)) + 1e4])
    grid = nb._make_grid(x, 0.17, 2)
    assert not nb._CellTable(np.zeros(600, dtype=np.int64), int(np.prod(grid.shape))).dense
    check_pairs(build_pairs(x, 450, 0.17), x, 450, 0.17)
    with pytest.raises(ValueError, match="cells"):
        build_pairs(np.array([[0.0, 0, 0], [1e9, 1e9, 1e9]]), 2, 1e-3)


def test_edge_cases():
    empty = build_pairs(np.zeros((0, 3)), 0, 1.0)
    assert empty.n_pairs == 0 and empty.rij.shape == (0, 3) and empty.i.dtype == np.int32
    x = np.random.default_rng(5).random((50, 2))
    none = build_pairs(x, 0, 0.5)
    assert none.n_pairs == 0 and none.counts().shape == (0,)
    single = build_pairs(np.array([[1.0, 2.0]]), 1, 0.5)
    assert single.n_pairs == 0 and single.indptr().tolist() == [0, 0]
    # Coincident distinct particles are neighbours (r = 0), a particle is never its own.
    dup = build_pairs(np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0]]), 3, 0.5)
    assert sorted(zip(dup.i.tolist(), dup.j.tolist())) == [(0, 1), (1, 0)]
    assert dup.r.tolist() == [0.0, 0.0]
    # 1D works too.
    x1 = np.sort(np.random.default_rng(6).random((200, 1)), axis=0)
    check_pairs(build_pairs(x1, 200, 0.03), x1, 200, 0.03)
    with pytest.raises(ValueError):
        build_pairs(np.zeros(5), 5, 1.0)
    with pytest.raises(ValueError):
        build_pairs(np.zeros((5, 2)), 6, 1.0)
    with pytest.raises(ValueError):
        build_pairs(np.zeros((5, 2)), 5, 0.0)
    with pytest.raises(ValueError, match="NaN"):
        build_pairs(np.array([[0.0, np.nan]]), 1, 1.0)


def test_pairs_helpers_and_pair_kernel():
    rng = np.random.default_rng(7)
    x = rng.random((400, 2))
    pairs = build_pairs(x, 300, 0.12)
    counts = pairs.counts()
    assert counts.sum() == pairs.n_pairs and counts.shape == (300,)
    ptr = pairs.indptr()
    a = 17
    np.testing.assert_array_equal(pairs.i[ptr[a]:ptr[a + 1]], a)
    sel = pairs.j < 300
    sub = pairs.select(sel)
    assert sub.n_pairs == sel.sum() and np.all(sub.j < 300) and np.all(np.diff(sub.i) >= 0)
    k = get_kernel("wendland_c2", 2)
    w, dw = pair_kernel(pairs, k, 0.06)
    np.testing.assert_allclose(w, k.w(pairs.r, 0.06), rtol=1e-14)
    np.testing.assert_allclose(dw, k.dwdr(pairs.r, 0.06), rtol=1e-14)


@pytest.mark.parametrize("periodic", [False, True])
def test_reuse_buffers(periodic):
    rng = np.random.default_rng(11)
    box = dict(box_lower=[0, 0], box_upper=[1, 1], periodic=periodic)
    x = rng.random((2000, 2))
    first = build_pairs(x, 1500, 0.05, **box)
    w, dw = pair_kernel(first, get_kernel("cubic", 2), 0.025)
    # Slightly moved particles: fewer or equal pairs fit in the old buffers (5% slack).
    x2 = x + rng.normal(scale=1e-3, size=x.shape)
    again = build_pairs(x2, 1500, 0.05, reuse=first, **box)
    for name in ("i", "j", "rij", "r"):
        assert np.shares_memory(getattr(again, name), getattr(first, name))
    fresh = build_pairs(x2, 1500, 0.05, **box)
    for name in ("i", "j", "rij", "r"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name))
    w2, dw2 = pair_kernel(again, get_kernel("cubic", 2), 0.025, out=(w, dw))
    assert np.shares_memory(w2, w) and np.shares_memory(dw2, dw)
    np.testing.assert_array_equal(w2, get_kernel("cubic", 2).w(fresh.r, 0.025))
    # Many more pairs than the buffers hold: the overflow path still gives the exact list.
    big = build_pairs(x2, 1500, 0.09, reuse=again, **box)
    ref = build_pairs(x2, 1500, 0.09, **box)
    assert big.n_pairs > 2 * again.n_pairs
    for name in ("i", "j", "rij", "r"):
        np.testing.assert_array_equal(getattr(big, name), getattr(ref, name))
    check_pairs(big, x2, 1500, 0.09, np.zeros(2) if periodic else None,
                np.ones(2) if periodic else None)
