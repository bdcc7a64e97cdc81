"""Neighbour pairs by a vectorized cell-linked list.

``build_pairs`` returns every ordered pair ``(i, j)`` with ``i < n_query`` (the owned rows come
first, ghosts after), ``j != i`` and ``|x_i - x_j| < rc``, sorted by ``i``. Both ``(i, j)`` and
``(j, i)`` appear when both are owned, so a per-particle sum is one scatter-add over ``i``.

How (no Python loop over particles):

1. Periodic dims (serial use, tests) are turned into plain ones: positions are wrapped into
   ``[lower, upper)`` and the particles within ``rc`` of a periodic face are copied, shifted
   by the box length, as extra candidates that map back to their source index (box length
   ``>= 2 rc``, so each pair has one image). In parallel runs the images arrive as ghosts.
2. All particles are binned into cells of edge ``rc / sub`` on a grid padded by ``sub`` empty
   layers, and sorted by cell key (row-major). Padding means a neighbour key is
   ``key + const`` with no bounds test.
3. The ``2 sub + 1`` neighbour cells along the last axis are consecutive keys, hence one
   contiguous *strip* of the sorted order: a particle has ``(2 sub + 1)^(dim-1)`` strips,
   each read from a cumulative cell-count table (or ``searchsorted`` on a sparse grid).
4. Owned particles are processed in chunks of bounded candidate count; the strips are
   expanded in particle-major order, so the accepted pairs come out sorted by ``i``.
5. Only ``(i, j)`` is kept per chunk (8 bytes/pair), written into buffers sized by the
   candidate count (only the used part becomes resident); ``r_ij`` and ``r`` are filled
   once at the end, so the resident peak stays near the size of the result
   (``4 + 4 + 8 dim + 8`` bytes per pair). ``reuse=`` recycles a previous step's buffers.

Performance note: pairs are sorted by ``i`` and candidates of consecutive ``i`` are read
together, so a spatially ordered particle store (e.g. sorted by cell now and then) keeps the
gathers cache friendly. The result does not depend on the order.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from .kernels import Kernel

BoolSpec = Union[None, bool, Sequence[bool], np.ndarray]

# Candidates (i, j-slot) examined per chunk: ~10 arrays of this length are live at once, so
# 2^17 keeps the working set ~10 MB (cache friendly, reused heap memory) while amortising
# the Python overhead per chunk.
_CHUNK_CANDIDATES = 1 << 17
# Pairs per chunk when filling r_ij / kernel values / operator sums.
_CHUNK_PAIRS = 1 << 17


@dataclass
class Pairs:
    """Ordered neighbour pairs, sorted by ``i``.

    ``i``, ``j``: int32 (int64 beyond 2^31 particles) indices; ``rij = x_i - x_j`` with shape
    (n_pairs, dim) (minimum image if periodic); ``r = |rij|``; ``n_query`` owned rows.
    """

    i: np.ndarray
    j: np.ndarray
    rij: np.ndarray
    r: np.ndarray
    n_query: int

    @property
    def n_pairs(self) -> int:
        return int(self.i.size)

    @property
    def dim(self) -> int:
        return int(self.rij.shape[1])

    def counts(self) -> np.ndarray:
        """Neighbours per owned particle, shape (n_query,)."""
        return np.bincount(self.i, minlength=self.n_query)

    def indptr(self) -> np.ndarray:
        """CSR row pointer (n_query + 1,): pairs of ``a`` are ``indptr[a]:indptr[a+1]``."""
        ptr = np.zeros(self.n_query + 1, dtype=np.int64)
        np.cumsum(self.counts(), out=ptr[1:])
        return ptr

    def select(self, sel: np.ndarray) -> "Pairs":
        """Sub-list of the pairs where the boolean mask ``sel`` is true (still sorted)."""
        sel = np.asarray(sel, dtype=bool)
        return Pairs(self.i[sel], self.j[sel], self.rij[sel], self.r[sel], self.n_query)


def pair_slices(n_pairs: int, size: int = _CHUNK_PAIRS) -> Iterator[slice]:
    """Contiguous slices covering ``range(n_pairs)`` in blocks of ``size``."""
    for s in range(0, n_pairs, size):
        yield slice(s, min(s + size, n_pairs))


def reuse_buffer(prev: Optional[np.ndarray], n: int, tail: Tuple[int, ...] = (),
                 dtype: type = np.float64) -> np.ndarray:
    """An (n, *tail) array, a prefix view of ``prev``'s buffer when that is large enough.

    Time loops rebuild pair arrays of nearly the same size every step; writing into the
    previous step's memory avoids fresh pages (page faults and kernel zeroing cost as much
    as the neighbour search itself on large runs). New buffers get 5% slack.
    """
    base = prev if prev is None or prev.base is None else prev.base
    if (isinstance(base, np.ndarray) and base.dtype == dtype and base.flags.c_contiguous
            and base.shape[1:] == tuple(tail) and base.shape[0] >= n):
        return base[:n]
    return np.empty((n + n // 20 + 16,) + tuple(tail), dtype=dtype)[:n]


def pair_kernel(pairs: Pairs, kernel: Kernel, h: float,
                out: Optional[Tuple[np.ndarray, np.ndarray]] = None
                ) -> Tuple[np.ndarray, np.ndarray]:
    """Kernel values per pair: ``(W(r_ij, h), W'(r_ij, h))``, each shape (n_pairs,).

    ``out``: the ``(w, dw)`` of a previous call, overwritten (see ``reuse_buffer``).
    """
    w = reuse_buffer(None if out is None else out[0], pairs.n_pairs)
    dw = reuse_buffer(None if out is None else out[1], pairs.n_pairs)
    # Chunked so the polynomial temporaries stay small next to the pair arrays.
    for s in pair_slices(pairs.n_pairs):
        w[s], dw[s] = kernel.w_dwdr(pairs.r[s], h)
    return w, dw


def _periodic_images(x: np.ndarray, per: np.ndarray, box_lower, box_upper, rc: float
                     ) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Wrapped positions plus shifted copies near periodic faces, and the copy -> source map."""
    dim = x.shape[1]
    if not per.any():
        return x, None
    if box_lower is None or box_upper is None:
        raise ValueError("periodic neighbour search needs box_lower and box_upper")
    lo = np.broadcast_to(np.asarray(box_lower, dtype=float), (dim,))
    up = np.broadcast_to(np.asarray(box_upper, dtype=float), (dim,))
    length = up - lo
    if np.any(length[per] < 2.0 * rc):
        raise ValueError(f"periodic box length {length[per].min():g} < 2*rc = {2 * rc:g}; "
                         "a pair could have two images")
    xe = x.copy()
    xe[:, per] = lo[per] + np.mod(x[:, per] - lo[per], length[per])
    src = np.arange(x.shape[0])
    for k in np.flatnonzero(per):  # loop over dims; corners come from repeated copying
        lo_side = np.flatnonzero(xe[:, k] < lo[k] + rc)
        hi_side = np.flatnonzero(xe[:, k] >= up[k] - rc)
        add_lo, add_hi = xe[lo_side], xe[hi_side]
        add_lo[:, k] += length[k]
        add_hi[:, k] -= length[k]
        xe = np.concatenate([xe, add_lo, add_hi])
        src = np.concatenate([src, src[lo_side], src[hi_side]])
    return xe, src


@dataclass
class _Grid:
    lower: np.ndarray      # (dim,) data minimum
    cell: float            # cell edge rc / sub
    shape: np.ndarray      # (dim,) int64 padded cells per dim
    strides: np.ndarray    # (dim,) int64 row-major strides of the padded grid
    strip_lo: np.ndarray   # (n_strips,) key offset of each strip's first cell
    strip_hi: np.ndarray   # (n_strips,) key offset of each strip's last cell
    sub: int

    def keys(self, x: np.ndarray) -> np.ndarray:
        c = np.floor((x - self.lower) / self.cell).astype(np.int64)
        # The clip only guards the last cell against round-off; +sub skips the padding.
        c = np.clip(c, 0, self.shape - 2 * self.sub - 1) + self.sub
        return c @ self.strides


def _make_grid(x: np.ndarray, rc: float, sub: int) -> _Grid:
    dim = x.shape[1]
    cell = rc / sub
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = np.floor((hi - lo) / cell) + 1 + 2 * sub
    if np.prod(span) > 2.0 ** 62:  # int64 cell keys would overflow
        raise ValueError(f"neighbour grid of {np.prod(span):.3g} cells (extent / rc too "
                         "large for int64 keys)")
    shape = span.astype(np.int64)
    strides = np.ones(dim, dtype=np.int64)
    for k in range(dim - 2, -1, -1):
        strides[k] = strides[k + 1] * shape[k + 1]
    # Strips: one per offset of the leading dims; the last-axis half-width shrinks where the
    # nearest point of the strip's cells is beyond rc (only matters for sub >= 3).
    axes = [np.arange(-sub, sub + 1)] * (dim - 1)
    pre = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim - 1) if dim > 1 \
        else np.zeros((1, 0), dtype=np.int64)
    gap2 = ((np.maximum(np.abs(pre) - 1, 0) * cell) ** 2).sum(axis=1)
    s = np.arange(sub + 1)
    ok = (np.maximum(s - 1, 0) * cell) ** 2 + gap2[:, None] < rc * rc
    half = np.where(ok, s, -1).max(axis=1)
    keep = half >= 0
    base = pre[keep] @ strides[:-1] if dim > 1 else np.zeros(1, dtype=np.int64)
    return _Grid(lo, cell, shape, strides, base - half[keep], base + half[keep], sub)


class _CellTable:
    """Position range in the cell-sorted order of any run of consecutive cell keys."""

    def __init__(self, keys_sorted: np.ndarray, n_cells: int) -> None:
        n = keys_sorted.size
        self.dense = n_cells <= 2 * n + (1 << 16)
        if self.dense:
            # cstart[k] = number of particles in cells with key < k.
            self.cstart = np.zeros(n_cells + 1, dtype=np.int64)
            np.cumsum(np.bincount(keys_sorted, minlength=n_cells), out=self.cstart[1:])
        else:
            # Sparse grid (clustered data, tiny rc): binary search instead of a big table.
            self.keys = keys_sorted

    def ranges(self, k_lo: np.ndarray, k_hi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Start and count of the particles with key in ``[k_lo, k_hi]``."""
        if self.dense:
            a = np.take(self.cstart, k_lo)
            return a, np.take(self.cstart, k_hi + 1) - a
        a = np.searchsorted(self.keys, k_lo, side="left")
        return a, np.searchsorted(self.keys, k_hi, side="right") - a


def _strips(qkey: np.ndarray, g: _Grid, table: _CellTable) -> Tuple[np.ndarray, np.ndarray]:
    """Start/count (nq, n_strips) of the neighbour strips of the query keys."""
    return table.ranges(qkey[:, None] + g.strip_lo, qkey[:, None] + g.strip_hi)


def _chunk_bounds(qkey: np.ndarray, g: _Grid, table: _CellTable) -> Tuple[np.ndarray, int]:
    """Query boundaries giving ~_CHUNK_CANDIDATES candidates per chunk; total candidates."""
    nq = qkey.size
    total = np.zeros(nq, dtype=np.int64)
    step = 1 << 16  # bounded temporaries for the (nq, n_strips) tables
    for q0 in range(0, nq, step):
        total[q0:q0 + step] = _strips(qkey[q0:q0 + step], g, table)[1].sum(axis=1)
    csum = np.cumsum(total)
    marks = np.arange(_CHUNK_CANDIDATES, csum[-1], _CHUNK_CANDIDATES)
    cuts = np.searchsorted(csum, marks, side="right") + 1
    return np.unique(np.concatenate([[0], np.minimum(cuts, nq), [nq]])), int(csum[-1])


def _chunk_pairs(q0: int, q1: int, qkey: np.ndarray, xc: List[np.ndarray],
                 xs: List[np.ndarray], order: np.ndarray, g: _Grid, table: _CellTable,
                 rc: float) -> Tuple[np.ndarray, np.ndarray]:
    """Accepted (i, j) for owned particles q0..q1-1, in particle-major order."""
    start, count = _strips(qkey, g, table)
    count_f = count.ravel()
    per_q = count.sum(axis=1)
    n_cand = int(per_q.sum())
    # Slot -> position in the cell-sorted order: arange minus a per-strip shift.
    shift = np.cumsum(count_f) - count_f - start.ravel()
    pos = np.arange(n_cand, dtype=np.int64) - np.repeat(shift, count_f)
    i = np.repeat(np.arange(q0, q1, dtype=order.dtype), per_q)
    r2 = np.zeros(n_cand)
    for k in range(len(xc)):
        d = np.take(xc[k], i) - np.take(xs[k], pos)  # take: faster than fancy indexing
        r2 += d * d
    keep = r2 < rc * rc
    i = np.compress(keep, i)
    j = np.take(order, np.compress(keep, pos))
    keep = j != i  # self pairs have r = 0 < rc; coincident distinct particles stay
    return np.compress(keep, i), np.compress(keep, j)


def _fill_vectors(x: np.ndarray, i: np.ndarray, j: np.ndarray, reuse: Optional[Pairs]
                  ) -> Tuple[np.ndarray, np.ndarray]:
    """``rij = x_i - x_j`` and ``r = |rij|``, chunk by chunk."""
    n_pairs, dim = i.size, x.shape[1]
    rij = reuse_buffer(None if reuse is None else reuse.rij, n_pairs, (dim,))
    r = reuse_buffer(None if reuse is None else reuse.r, n_pairs)
    for s in pair_slices(n_pairs):
        d = np.take(x, i[s], axis=0)
        d -= np.take(x, j[s], axis=0)
        rij[s] = d
        r[s] = np.sqrt(np.einsum("ij,ij->i", d, d))
    return rij, r


def _find_pairs(x: np.ndarray, n_query: int, rc: float, sub: int, idx_dtype: type,
                reuse: Optional[Pairs]) -> Tuple[np.ndarray, np.ndarray]:
    """(i, j) sorted by i for non-periodic positions ``x``; the cell-list core."""
    g = _make_grid(x, rc, sub)
    key = g.keys(x)
    order = np.argsort(key, kind="stable").astype(idx_dtype)
    table = _CellTable(np.take(key, order), int(np.prod(g.shape)))
    qkey = key[:n_query]
    # Columns: contiguous 1D gathers per dimension (query side by i, candidates by slot).
    xc = [np.ascontiguousarray(x[:n_query, k]) for k in range(x.shape[1])]
    xs = [np.take(x[:, k], order) for k in range(x.shape[1])]
    bounds, n_cand = _chunk_bounds(qkey, g, table)
    # The candidate count bounds the pair count, so chunks are written straight into
    # buffers of that size; pages past the pairs actually found are never touched, hence
    # never resident (no lists to merge, no second copy).
    ibuf = reuse_buffer(None if reuse is None else reuse.i, n_cand, dtype=idx_dtype)
    jbuf = reuse_buffer(None if reuse is None else reuse.j, n_cand, dtype=idx_dtype)
    n = 0
    for q0, q1 in zip(bounds[:-1], bounds[1:]):
        a, b = _chunk_pairs(int(q0), int(q1), qkey[q0:q1], xc, xs, order, g, table, rc)
        ibuf[n:n + a.size] = a
        jbuf[n:n + a.size] = b
        n += a.size
    return ibuf[:n], jbuf[:n]


def build_pairs(x: np.ndarray, n_query: int, rc: float,
                box_lower: Optional[Sequence[float]] = None,
                box_upper: Optional[Sequence[float]] = None,
                periodic: BoolSpec = None, sub: int = 2,
                reuse: Optional[Pairs] = None) -> Pairs:
    """All ordered pairs ``(i, j)``, ``i < n_query``, ``j != i``, ``|x_i - x_j| < rc``.

    ``x``: (n, dim) positions, owned rows first. ``periodic``: bool or per-dim flags; flagged
    dims wrap in ``[box_lower, box_upper)`` with the minimum image (box length >= 2 rc);
    box bounds are ignored along other dims. ``sub``: cells per ``rc`` (2 examines ~30%
    fewer candidates than 1 in 2D, ~40% in 3D). ``reuse``: the ``Pairs`` of a previous
    step, whose arrays are overwritten (no fresh memory when the count did not grow much).
    Returns ``Pairs`` sorted by ``i``.
    """
    x = np.ascontiguousarray(x, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"x must have shape (n, dim), got {x.shape}")
    n, dim = x.shape
    if not 0 <= n_query <= n:
        raise ValueError(f"n_query={n_query} outside [0, {n}]")
    if not np.isfinite(x).all():
        raise ValueError("particle positions contain NaN or inf")
    if not (np.isfinite(rc) and rc > 0):
        raise ValueError(f"cut-off radius must be positive and finite, got {rc}")
    if int(sub) < 1:
        raise ValueError(f"sub must be >= 1, got {sub}")
    per = np.broadcast_to(np.asarray(False if periodic is None else periodic, dtype=bool),
                          (dim,))
    xe, src = _periodic_images(x, per, box_lower, box_upper, rc)
    idx_dtype = np.int32 if xe.shape[0] < 2 ** 31 - 1 else np.int64
    if n_query == 0:
        return Pairs(np.zeros(0, idx_dtype), np.zeros(0, idx_dtype),
                     np.zeros((0, dim)), np.zeros(0), 0)
    i, j = _find_pairs(xe, int(n_query), float(rc), int(sub), idx_dtype, reuse)
    rij, r = _fill_vectors(xe, i, j, reuse)
    if src is not None:
        j[:] = np.take(src.astype(idx_dtype), j)  # images back to their source particle
    return Pairs(i, j, rij, r, int(n_query))
