"""SPH sums over neighbour pairs, vectorized (scatter-add with ``np.bincount``).

Conventions (DESIGN.md, "Numerics"): for a pair ``(a, b) = (i, j)``

    r_ab = r_a - r_b,   u_ab = u_a - u_b,   grad_a W_ab = W'(r) r_ab / r,
    F_ab = r_ab . grad_a W_ab / (r^2 + eps^2) = W'(r) r / (r^2 + eps^2)  (<= 0),
    eps^2 = (0.01 h)^2  (paper eq. 2),   V_b = m_b / rho_b.

With the lattice moment ``m = -(1/d) sum_b V_b r_ab W'(r_ab)`` of a regular lattice, away from
boundaries: gradient of ``c . x`` is ``m c``, divergence of ``u = x`` is ``d m``, the ``F_ab``
Laplacian of ``|x|^2`` is ``2 d m_F`` with ``m_F = -(1/d) sum V r^3 W'/(r^2 + eps^2)``
(``m_F = m`` for ``eps = 0``; ``m_F / m - 1 ~ -1e-4`` at ``h = 1.3 dx``).

Per-particle inputs (``f``, ``u``, ``V``, ``p``, ``rho``, ``m``) are indexed by particle over
owned + ghost rows (length n); results have one row per owned particle (``n_query``).
Per-pair inputs (``w``, ``dwdr``, ``sel``) have length ``pairs.n_pairs``. Every operator takes
an optional boolean per-pair mask ``sel`` (e.g. liquid neighbours only); masked pairs simply
drop out of the sum. Sums are done in pair chunks: small temporaries, cache friendly.
"""
from __future__ import annotations

from typing import Callable, List, Optional, Tuple, Union

import numpy as np

from .kernels import Kernel
from .neighbors import Pairs, pair_slices

EPS_FACTOR = 0.01  # eps = 0.01 h in F_ab (paper eq. 2)

PairValues = Callable[[slice], List[np.ndarray]]


def _scatter(pairs: Pairs, n_query: int, ncomp: int, values: PairValues,
             sel: Optional[np.ndarray]) -> np.ndarray:
    """out[a, c] = sum over pairs (a, b) of values(s)[c] (times sel): shape (n_query, ncomp)."""
    out = np.zeros((n_query, ncomp))
    for s in pair_slices(pairs.n_pairs):
        i = pairs.i[s]
        # Pairs are sorted by i, so a chunk touches rows i[0]..i[-1] only: a short bincount.
        i0, i1 = int(i[0]), int(i[-1]) + 1
        loc = i - i0
        mask = None if sel is None else np.asarray(sel[s], dtype=float)
        for c, v in enumerate(values(s)):
            if mask is not None:
                v = v * mask
            out[i0:i1, c] += np.bincount(loc, weights=v, minlength=i1 - i0)
    return out


def _particle(a: np.ndarray) -> np.ndarray:
    """Per-particle input as a C-contiguous float array (fast np.take)."""
    return np.ascontiguousarray(a, dtype=float)


def _gfac(pairs: Pairs, dwdr: np.ndarray, s: slice) -> np.ndarray:
    """``W'(r) / r`` per pair; 0 at r = 0 (W'(0) = 0 for all kernels), so grad W is safe."""
    r = pairs.r[s]
    return dwdr[s] / np.where(r > 0.0, r, 1.0)


def grad_kernel(pairs: Pairs, dwdr: np.ndarray) -> np.ndarray:
    """``grad_a W_ab = W'(r) r_ab / r`` per pair, shape (n_pairs, dim)."""
    return pairs.rij * _gfac(pairs, dwdr, slice(None))[:, None]


def pair_F(pairs: Pairs, dwdr: np.ndarray, h: float,
           eps_factor: float = EPS_FACTOR) -> np.ndarray:
    """``F_ab = r_ab . grad_a W_ab / (r^2 + eps^2) = W' r / (r^2 + eps^2)`` (eq. 2), <= 0."""
    r = pairs.r
    return dwdr * r / (r * r + (eps_factor * h) ** 2)


def neighbour_mask(pairs: Pairs, flags: np.ndarray) -> np.ndarray:
    """Per-pair mask ``sel = flags[j]`` from a per-particle boolean (e.g. ``phase == LIQUID``)."""
    return np.take(np.asarray(flags, dtype=bool), pairs.j)


def kernel_sum(pairs: Pairs, values: np.ndarray, n_query: int,
               sel: Optional[np.ndarray] = None) -> np.ndarray:
    """Generic scatter-add ``out_a = sum_b values_ab``; values (n_pairs,) or (n_pairs, k)."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        return _scatter(pairs, n_query, 1, lambda s: [values[s]], sel)[:, 0]
    k = values.shape[1]
    return _scatter(pairs, n_query, k, lambda s: [values[s, c] for c in range(k)], sel)


def number_density(pairs: Pairs, w: np.ndarray, n_query: int, w0: float,
                   sel: Optional[np.ndarray] = None) -> np.ndarray:
    """``sigma_a = W(0) + sum_b W_ab`` (``w0 = kernel.w(0, h)``: the self term)."""
    return w0 + kernel_sum(pairs, w, n_query, sel)


def gradient(pairs: Pairs, dwdr: np.ndarray, f: np.ndarray, V: np.ndarray, n_query: int,
             L: Optional[np.ndarray] = None, sel: Optional[np.ndarray] = None) -> np.ndarray:
    """Difference-form gradient ``(grad f)_a = L_a sum_b V_b (f_b - f_a) grad_a W_ab``.

    Without ``L`` (identity) a linear field gives ``m c`` on a full lattice; with the
    Bonet–Lok matrices of ``correction_matrices`` it is exact. Shape (n_query, dim).
    """
    f, V = _particle(f), _particle(V)
    dim = pairs.dim

    def values(s: slice) -> List[np.ndarray]:
        c = (np.take(f, pairs.j[s]) - np.take(f, pairs.i[s])) * np.take(V, pairs.j[s])
        c *= _gfac(pairs, dwdr, s)
        return [c * pairs.rij[s, k] for k in range(dim)]

    g = _scatter(pairs, n_query, dim, values, sel)
    # L_a does not depend on b, so it factors out of the sum: one small matvec per particle.
    return g if L is None else np.einsum("akl,al->ak", L, g)


def gradient_symmetric(pairs: Pairs, dwdr: np.ndarray, p: np.ndarray, rho: np.ndarray,
                       m: np.ndarray, n_query: int,
                       sel: Optional[np.ndarray] = None) -> np.ndarray:
    """Momentum-form ``G_a = sum_b m_b (p_a + p_b) / (rho_a rho_b) grad_a W_ab``.

    Sign: this is the pressure gradient over density, ``~ grad p / rho``; the acceleration of
    eq. 1 is ``-G_a`` (the caller applies the minus). Pairwise antisymmetric, so it
    conserves momentum. Shape (n_query, dim).
    """
    p, rho, m = _particle(p), _particle(rho), _particle(m)
    dim = pairs.dim

    def values(s: slice) -> List[np.ndarray]:
        i, j = pairs.i[s], pairs.j[s]
        c = np.take(m, j) * (np.take(p, i) + np.take(p, j))
        c /= np.take(rho, i) * np.take(rho, j)
        c *= _gfac(pairs, dwdr, s)
        return [c * pairs.rij[s, k] for k in range(dim)]

    return _scatter(pairs, n_query, dim, values, sel)


def velocity_gradient(pairs: Pairs, dwdr: np.ndarray, u: np.ndarray, V: np.ndarray,
                      n_query: int, L: Optional[np.ndarray] = None,
                      sel: Optional[np.ndarray] = None) -> np.ndarray:
    """``(grad u)_a[k, l] = sum_b V_b (u_b - u_a)_k (L_a grad_a W_ab)_l``, (n_query, d, d)."""
    u, V = _particle(u), _particle(V)
    dim = pairs.dim

    def values(s: slice) -> List[np.ndarray]:
        i, j = pairs.i[s], pairs.j[s]
        c = np.take(V, j) * _gfac(pairs, dwdr, s)
        du = np.take(u, j, axis=0) - np.take(u, i, axis=0)
        return [du[:, k] * c * pairs.rij[s, l] for k in range(dim) for l in range(dim)]

    g = _scatter(pairs, n_query, dim * dim, values, sel).reshape(n_query, dim, dim)
    # G_raw L^T: the correction acts on the kernel-gradient index l.
    return g if L is None else np.einsum("akm,alm->akl", g, L)


def divergence(pairs: Pairs, dwdr: np.ndarray, u: np.ndarray, V: np.ndarray, n_query: int,
               L: Optional[np.ndarray] = None,
               sel: Optional[np.ndarray] = None) -> np.ndarray:
    """``(div u)_a = -sum_b V_b u_ab . (L_a grad_a W_ab)``; ``d m`` for ``u = x`` on a lattice.

    With ``L`` it is the trace of the corrected velocity gradient (exact for linear u).
    """
    if L is not None:
        return np.trace(velocity_gradient(pairs, dwdr, u, V, n_query, L, sel), axis1=1, axis2=2)
    # Contiguous columns: np.take on a strided column would copy the whole column per chunk.
    cols = [_particle(u[:, k]) for k in range(pairs.dim)]
    V = _particle(V)

    def values(s: slice) -> List[np.ndarray]:
        i, j = pairs.i[s], pairs.j[s]
        dot = np.zeros(i.size)
        for k, uk in enumerate(cols):
            dot += (np.take(uk, i) - np.take(uk, j)) * pairs.rij[s, k]
        return [-dot * np.take(V, j) * _gfac(pairs, dwdr, s)]

    return _scatter(pairs, n_query, 1, values, sel)[:, 0]


def laplacian(pairs: Pairs, dwdr: np.ndarray, f: np.ndarray, V: np.ndarray, n_query: int,
              h: float, eps_factor: float = EPS_FACTOR,
              sel: Optional[np.ndarray] = None) -> np.ndarray:
    """``(lap f)_a = 2 sum_b V_b (f_a - f_b) F_ab`` (eq. 2 form); ``2 d m_F`` for ``|x|^2``.

    Positive on ``|x|^2`` because ``F_ab <= 0``. ``f`` is (n,) or (n, k) (e.g. velocity).
    """
    f = np.asarray(f, dtype=float)
    eps2 = (eps_factor * h) ** 2
    ncomp = 1 if f.ndim == 1 else f.shape[1]
    cols = [_particle(c) for c in f.reshape(f.shape[0], ncomp).T]
    V = _particle(V)

    def values(s: slice) -> List[np.ndarray]:
        i, j = pairs.i[s], pairs.j[s]
        r = pairs.r[s]
        c = 2.0 * np.take(V, j) * dwdr[s] * r / (r * r + eps2)
        return [(np.take(fk, i) - np.take(fk, j)) * c for fk in cols]

    out = _scatter(pairs, n_query, ncomp, values, sel)
    return out[:, 0] if f.ndim == 1 else out


def _min_eig_sym(M: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of stacked symmetric 1x1, 2x2 or 3x3 matrices (closed form)."""
    d = M.shape[-1]
    if d == 1:
        return M[:, 0, 0].copy()
    if d == 2:
        a, b, c = M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]
        return 0.5 * (a + c) - np.sqrt(0.25 * (a - c) ** 2 + b * b)
    # Smith (1961): eigenvalues q + 2 p cos(phi + 2 pi k / 3) of a symmetric 3x3 matrix.
    q = np.trace(M, axis1=1, axis2=2) / 3.0
    off = M[:, 0, 1] ** 2 + M[:, 0, 2] ** 2 + M[:, 1, 2] ** 2
    dg = np.diagonal(M, axis1=1, axis2=2) - q[:, None]
    p = np.sqrt(((dg * dg).sum(axis=1) + 2.0 * off) / 6.0)
    ps = np.where(p > 0, p, 1.0)
    B = (M - q[:, None, None] * np.eye(3)) / ps[:, None, None]
    det_b = np.einsum("ak,ak->a", B[:, 0], np.cross(B[:, 1], B[:, 2]))  # LAPACK det is slow
    phi = np.arccos(np.clip(0.5 * det_b, -1.0, 1.0)) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)


def _inv_small(M: np.ndarray) -> np.ndarray:
    """Inverse of stacked 1x1/2x2/3x3 matrices by the adjugate (np.linalg.inv is ~10x slower)."""
    d = M.shape[-1]
    if d == 1:
        return 1.0 / M
    if d == 2:
        adj = np.stack([np.stack([M[:, 1, 1], -M[:, 0, 1]], -1),
                        np.stack([-M[:, 1, 0], M[:, 0, 0]], -1)], 1)
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        return adj / det[:, None, None]
    c0, c1, c2 = M[:, :, 0], M[:, :, 1], M[:, :, 2]
    # Rows of the inverse are the cross products of the columns over det.
    adj = np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], 1)
    det = np.einsum("ak,ak->a", c0, adj[:, 0])
    return adj / det[:, None, None]


def correction_matrices(pairs: Pairs, dwdr: np.ndarray, V: np.ndarray, n_query: int,
                        sel: Optional[np.ndarray] = None, tol: float = 1e-2,
                        return_valid: bool = False
                        ) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
    """Bonet–Lok kernel-gradient correction ``L_a = M_a^{-1}``, shape (n_query, d, d).

    ``M_a = sum_b V_b (r_b - r_a) (x) grad_a W_ab = -sum_b V_b (W'/r) r_ab (x) r_ab``: symmetric
    and positive semi-definite (so the ``(x)`` order does not matter), ``m I`` on a full
    lattice. With ``L_a``, ``gradient``/``divergence`` are exact for linear fields. Where the
    smallest eigenvalue of ``M_a`` is below ``tol`` (few or collinear neighbours; ``M`` is
    dimensionless, ~1 at full support) ``L_a = I``, which bounds the amplification by 1/tol.
    ``return_valid``: also return the boolean mask of corrected particles.
    """
    dim = pairs.dim
    idx = [(k, l) for k in range(dim) for l in range(k, dim)]
    V = _particle(V)

    def values(s: slice) -> List[np.ndarray]:
        c = -np.take(V, pairs.j[s]) * _gfac(pairs, dwdr, s)
        return [c * pairs.rij[s, k] * pairs.rij[s, l] for k, l in idx]

    upper = _scatter(pairs, n_query, len(idx), values, sel)
    M = np.empty((n_query, dim, dim))
    for c, (k, l) in enumerate(idx):
        M[:, k, l] = M[:, l, k] = upper[:, c]
    valid = _min_eig_sym(M) > tol
    L = np.broadcast_to(np.eye(dim), M.shape).copy()
    if valid.any():
        L[valid] = _inv_small(M[valid])
    return (L, valid) if return_valid else L


def _lattice_r(kernel: Kernel, h: float, dx: float, dim: Optional[int]) -> Tuple[np.ndarray, int]:
    """Distances of the regular-lattice points inside the support (origin excluded)."""
    dim = kernel.dim if dim is None else int(dim)
    if dim != kernel.dim:
        raise ValueError(f"kernel is normalised for dim={kernel.dim}, asked for dim={dim}")
    k = int(np.ceil(kernel.support * h / dx))
    ax = np.arange(-k, k + 1) * dx
    grid = np.stack(np.meshgrid(*([ax] * dim), indexing="ij"), -1).reshape(-1, dim)
    r = np.sqrt((grid * grid).sum(axis=1))
    return r[(r > 0) & (r < kernel.support * h)], dim


def lattice_moment(kernel: Kernel, h: float, dx: float, dim: Optional[int] = None) -> float:
    """``m = -(1/d) sum_b V_b r_ab W'(r_ab)`` over a square/cubic lattice, ``V_b = dx^d``."""
    r, dim = _lattice_r(kernel, h, dx, dim)
    return float(-(dx ** dim) * np.sum(r * kernel.dwdr(r, h)) / dim)


def lattice_laplacian_moment(kernel: Kernel, h: float, dx: float, dim: Optional[int] = None,
                             eps_factor: float = EPS_FACTOR) -> float:
    """``m_F = -(1/d) sum_b V_b r^3 W'/(r^2 + eps^2)``: ``laplacian(|x|^2) = 2 d m_F``."""
    r, dim = _lattice_r(kernel, h, dx, dim)
    f = r ** 3 * kernel.dwdr(r, h) / (r * r + (eps_factor * h) ** 2)
    return float(-(dx ** dim) * np.sum(f) / dim)


def lattice_F_sum(kernel: Kernel, h: float, dx: float, dim: Optional[int] = None,
                  eps_factor: float = EPS_FACTOR) -> float:
    """``sum_b V_b F_ab`` over a full lattice (< 0): the full-support value behind eq. 4's kappa."""
    r, dim = _lattice_r(kernel, h, dx, dim)
    f = r * kernel.dwdr(r, h) / (r * r + (eps_factor * h) ** 2)
    return float((dx ** dim) * np.sum(f))
