"""Small numerical pieces the physics models share: unit vectors, a scatter-add onto the owned
rows, and the Bonet–Lok correction matrix with its batched inverse."""
from __future__ import annotations

import numpy as np


def unit(v: np.ndarray, floor: float | np.ndarray = 0.0) -> tuple:
    """Unit vectors of the rows of ``v`` and the mask of rows with ``|v| > floor`` (the other
    rows get 0: a direction that is not there is no direction)."""
    mag = np.sqrt(np.einsum("ak,ak->a", v, v))
    ok = mag > floor
    out = np.zeros_like(v)
    out[ok] = v[ok] / mag[ok, None]
    return out, ok


def scatter_sum(i: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``out[a] = sum of values[p] over the pairs p with i[p] = a``, for (n_pairs,) or
    (n_pairs, k) values, onto ``n`` rows."""
    if values.ndim == 1:
        return np.bincount(i, weights=values, minlength=n)
    from ..pairloops import scatter_rows
    return scatter_rows(i, np.ascontiguousarray(values, dtype=float), n)


def scatter_outer(i: np.ndarray, a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """``out[r] = sum of a[p] (x) b[p] over the pairs p with i[p] = r``, (n, d, d): the
    per-row sums of outer products a gradient or a divergence is made of."""
    from .. import pairloops
    return pairloops.scatter_outer(i, np.ascontiguousarray(a, float),
                                   np.ascontiguousarray(b, float), n)


def scatter_reduce(ufunc, i: np.ndarray, values: np.ndarray, n: int, fill: float) -> np.ndarray:
    """``out[a] = ufunc.reduce(values[p] for the pairs p with i[p] = a)``, ``fill`` where a row
    has none; ``i`` must be sorted (pair lists are). A segmented reduce: ``ufunc.at`` is slow."""
    out = np.full(n, fill)
    if len(values):
        starts = np.flatnonzero(np.r_[True, i[1:] != i[:-1]])
        out[i[starts]] = ufunc.reduceat(values, starts)
    return out


def correction_matrix(i: np.ndarray, rij: np.ndarray, vgrad: np.ndarray, n: int) -> np.ndarray:
    """The Bonet–Lok matrix ``M_a = -sum_b V_b r_ab (x) grad_a W_ab`` (n, d, d), from the pairs'
    rows ``i``, separations ``r_ab`` and weighted gradients ``V_b grad_a W_ab`` (``vgrad``; a
    weight may drop neighbours). ``M_a^{-1}`` times a kernel sum makes it exact for a linear
    field on whatever neighbours entered (Bonet & Lok 1999). Symmetric on a symmetric support;
    filled as such from its upper triangle."""
    dim = rij.shape[1]
    M = np.empty((n, dim, dim))
    for k in range(dim):
        for m in range(k, dim):
            M[:, k, m] = M[:, m, k] = -np.bincount(i, weights=rij[:, k] * vgrad[:, m],
                                                   minlength=n)
    return M


def inv_small(M: np.ndarray) -> np.ndarray:
    """Inverse of stacked 1x1/2x2/3x3 matrices by the adjugate, ``M^{-1} = adj(M) / det(M)``
    (faster than np.linalg.inv on batches of hundreds to thousands: docs/validation.md, "The
    whole step")."""
    d = M.shape[-1]
    if d == 1:
        return 1.0 / M
    if d == 2:
        adj = np.stack([np.stack([M[:, 1, 1], -M[:, 0, 1]], -1),
                        np.stack([-M[:, 1, 0], M[:, 0, 0]], -1)], 1)
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        return adj / det[:, None, None]
    c0, c1, c2 = M[:, :, 0], M[:, :, 1], M[:, :, 2]
    # rows of the inverse are the cross products of the columns over det
    adj = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], 1)
    det = np.einsum("ak,ak->a", c0, adj[:, 0])
    return adj / det[:, None, None]
