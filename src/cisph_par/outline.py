"""Outlines of a phase sampled on a grid: the liquid's area (:func:`liquid_area`) and the area,
perimeter and circularity of a phase's body (:func:`body_outline`, the rising bubble and the
oscillating drop).

A colour ``c(x)`` built from kernel sums of the particles is sampled at the cell centres of a
grid of spacing ``s ~ dx / AREA_REFINE`` over the domain (:func:`_sample_grid`); the outline is
``c = 1/2``. The area is ``prod(s) sum_i f_i``, ``f_i`` the share of cell ``i`` where
``c >= 1/2`` (a linear ramp in ``c`` across the cell, :func:`_inside_fraction`, so the area
moves smoothly with the outline); the perimeter (2D) is the length of the ``c = 1/2`` contour
through the grid by marching squares (:func:`_contour_length`): linear interpolation along the
cell edges, a segment per cut-off corner, so a smooth closed curve of curvature radius ``R``
is measured to ``O((s/R)^2)``.

Each rank samples its own box ``lo <= x < hi`` within ``rc`` of the particles concerned
(owned + ghost: the halo reaches ``rc + skin`` past the box, so ``c`` is complete there) and
the sums are reduced; a cell of the contour belongs to the rank of its lower corner sample,
so the ranks' cells tile the grid. Collective.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Iterator

import numpy as np

from . import GAS, LIQUID

if TYPE_CHECKING:
    from .integrator import Simulation

# The grid's spacing s = dx / AREA_REFINE. Why 4: the sub-cell ramp (_inside_fraction) is
# exact where the outline is straight and c linear across a cell, and leaves about
# s^2 / (8 h) of area per unit outline where they are not (c's curvature across the outline,
# |c''/c'| <~ 1/h), i.e. s / 42 at h = 1.3 dx: well under the outline's own error (corners
# round over a kernel radius; a flat lattice edge reads c = 0.49, 0.01 dx inside the half
# spacing). Each halving of s costs 2^dim.
AREA_REFINE = 4
# Bounds on the temporaries: sample points per slab of the grid (one float64 array of about
# this size) and (particle, stencil point) pairs per chunk (~4 live arrays).
_AREA_SLAB = 1 << 21
_AREA_PAIRS = 1 << 18
# Below this share of a full kernel sum the fluid is absent (walls, empty domain): c = 0 there.
_NO_FLUID = 1e-6


def _sample_grid(sim: Simulation) -> tuple:
    """The domain's cell-centred sample grid: lower corner, spacing ``s`` and count ``N`` per
    axis; point ``i`` at ``lower + (i + 1/2) s``, ``s`` the nearest to ``dx / AREA_REFINE``
    that fits the domain (exactly that when the domain is a whole number of dx)."""
    lower = np.asarray(sim.cfg.domain.lower, float)
    length = np.asarray(sim.cfg.domain.upper, float) - lower
    n = np.maximum(np.rint(length * AREA_REFINE / sim.dx), 1).astype(np.int64)
    return lower, length / n, n


def _first_sample(y: np.ndarray, lower: np.ndarray, s: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Index of the first sample point at or above ``y`` per axis, clipped to ``[0, N]``
    (``y = -inf`` gives 0, ``+inf`` gives N). Every rank computes a shared cut alike, so the
    ranks' index ranges tile the grid."""
    with np.errstate(invalid="ignore"):
        return np.clip(np.ceil((y - lower) / s - 0.5), 0, n).astype(np.int64)


def _stencil(rc: float, s: np.ndarray) -> np.ndarray:
    """Offsets ``o`` (k, dim) from a particle's base sample ``floor(u)`` (``u`` its position in
    sample units, less 1/2) whose point can lie within ``rc``: the point is ``(o - frac) s``
    away with ``frac`` in [0, 1), at least ``max(o - 1, -o, 0) s`` per axis."""
    k = np.ceil(rc / s).astype(np.int64)
    axes = [np.arange(-kd, kd + 2) for kd in k]
    off = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(s))
    gap = np.maximum(np.maximum(off - 1, -off), 0) * s
    return off[np.sum(gap * gap, axis=1) < rc * rc]


def _splat(c: np.ndarray, first: np.ndarray, base: np.ndarray, frac: np.ndarray,
           weight: np.ndarray, off: np.ndarray, s: np.ndarray, kernel, h: float) -> None:
    """``c[i - first] += weight_b W(|x_i - x_b|)`` for every particle ``b`` and stencil point
    ``i = base_b + o``, all inside ``c`` (the caller pads it). The sample grid is regular, so
    it is its own cell list: a particle's neighbours are fixed offsets from its base sample,
    and the flat key of a pair is ``key(base_b) + key(o)``. Particles sorted by their base
    row make each chunk's bincount only a band of rows long."""
    strides = np.r_[np.cumprod(np.asarray(c.shape)[::-1])[::-1][1:], 1]
    flat, okey = c.reshape(-1), off @ strides
    step = max(_AREA_PAIRS // len(off), 1)
    for p0 in range(0, len(base), step):
        sl = slice(p0, p0 + step)
        key = ((base[sl] - first) @ strides)[:, None] + okey
        r2 = np.zeros(key.shape)
        for d in range(len(s)):          # loop over axes, vectorised over pairs
            r2 += ((off[:, d] - frac[sl, d, None]) * s[d]) ** 2
        w = kernel.w(np.sqrt(r2), h) * weight[sl, None]
        k0 = int(key.min())
        flat[k0:int(key.max()) + 1] += np.bincount((key - k0).ravel(), weights=w.ravel())


def _inside_fraction(c: np.ndarray) -> np.ndarray:
    """Share of each interior sample's cell where ``c >= 1/2``, from ``c`` padded by one sample
    on every side: ``clip(1/2 + (c - 1/2) / D, 0, 1)``, ``D = sum_d |c(i + e_d) - c(i - e_d)| / 2``
    (``sum_d s_d |dc/dx_d|`` by central differences: the change of ``c`` across the cell along
    its gradient, so a flat outline along an axis is placed exactly). The ramp makes the area
    move smoothly with the outline instead of in steps of a row of samples (a plain count of
    ``c >= 1/2`` jumps by 2% when a 0.5 x 1 box at dx 0.05 moves); ``D = 0`` falls back to it."""
    dim = c.ndim
    core = (slice(1, -1),) * dim
    D = np.zeros(c[core].shape)
    for d in range(dim):
        hi = tuple(slice(2, None) if k == d else slice(1, -1) for k in range(dim))
        lo = tuple(slice(None, -2) if k == d else slice(1, -1) for k in range(dim))
        D += 0.5 * np.abs(c[hi] - c[lo])
    e = c[core] - 0.5
    ramp = np.divide(e, D, out=np.where(e >= 0, np.inf, -np.inf), where=D > 0)
    return np.clip(0.5 + ramp, 0.0, 1.0)


# Marching squares: the corners of a cell (c00, c10, c11, c01, counter-clockwise) and, for each,
# the two edges it touches (edges: 0 bottom c00-c10, 1 right c10-c11, 2 top c01-c11, 3 left
# c00-c01).
_CORNER_EDGES = ((0, 3), (0, 1), (1, 2), (2, 3))


def _contour_length(c: np.ndarray, s: np.ndarray) -> float:
    """Length of the ``c = 1/2`` contour (2D) through the cells whose lower corner is an
    interior sample of ``c`` (padded by one sample on every side, as for
    :func:`_inside_fraction`). A sample is inside where ``c >= 1/2``; an edge whose ends
    differ is cut where the linear interpolant crosses 1/2; a cell with two cuts has one
    segment, a saddle (four cuts) two, each cutting off a corner whose side differs from the
    cell's mean (the usual resolution of the ambiguous case)."""
    q = [c[1:-1, 1:-1], c[2:, 1:-1], c[2:, 2:], c[1:-1, 2:]]     # c00, c10, c11, c01
    inside = [a >= 0.5 for a in q]
    # the cut on each edge, as a point in cell units (0..1 per axis); NaN where not cut
    ends = ((0, 1, 0), (1, 2, 1), (3, 2, 0), (0, 3, 1))     # (from, to, the axis it runs along)
    origin = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (0.0, 0.0))
    cut, pts = [], []
    for (a, b, axis), o in zip(ends, origin):
        ca, cb = q[a], q[b]
        hit = inside[a] != inside[b]
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(hit, (0.5 - ca) / (cb - ca), np.nan)
        p = [np.full(ca.shape, o[0]), np.full(ca.shape, o[1])]
        p[axis] = p[axis] + t
        cut.append(hit)
        pts.append((p[0] * s[0], p[1] * s[1]))
    ncut = sum(h.astype(np.int64) for h in cut)
    centre = (sum(q) / 4.0) >= 0.5
    total = 0.0
    for k, (e1, e2) in enumerate(_CORNER_EDGES):
        # two cuts: the segment joins the cut edges of the corner that differs from the rest
        # (each such segment is counted at one of its two corners: the one that is alone on its
        # side, or for a diagonal pair the one on the cell's minority side)
        alone = inside[k] != inside[(k + 1) % 4]
        alone &= inside[k] != inside[(k + 3) % 4]
        two = (ncut == 2) & alone & (inside[k] != inside[(k + 2) % 4])
        four = (ncut == 4) & (inside[k] != centre)
        sel = two | four
        if np.any(sel):
            dx_ = pts[e1][0][sel] - pts[e2][0][sel]
            dy_ = pts[e1][1][sel] - pts[e2][1][sel]
            total += float(np.sum(np.hypot(dx_, dy_)))
    # two cuts on opposite edges (two adjacent corners on each side): a straight crossing
    for e1, e2 in ((0, 2), (1, 3)):
        sel = (ncut == 2) & cut[e1] & cut[e2]
        if np.any(sel):
            dx_ = pts[e1][0][sel] - pts[e2][0][sel]
            dy_ = pts[e1][1][sel] - pts[e2][1][sel]
            total += float(np.sum(np.hypot(dx_, dy_)))
    return total


def _slabs(sets: list, i0: np.ndarray, i1: np.ndarray, lower: np.ndarray, s: np.ndarray,
           sim: Simulation) -> Iterator[list]:
    """For the samples ``i0 <= i < i1``, in slabs of rows along axis 0: per slab, one array of
    ``sum_b weight_b W(|x - x_b|)`` per ``(x, weight)`` in ``sets``, over the slab's samples
    and one more past each face (for the ramp and the contour's cells)."""
    if np.any(i1 <= i0):
        return
    off = _stencil(sim.rc, s)
    omin, omax = off.min(axis=0), off.max(axis=0)
    pad = omax - omin
    sorted_sets = []
    for x, weight in sets:
        u = (x - lower) / s - 0.5
        base = np.floor(u).astype(np.int64)
        order = np.argsort(base[:, 0], kind="stable")
        sorted_sets.append((base[order], (u - base)[order], weight[order]))
    rows = max(int(_AREA_SLAB // np.prod(i1[1:] - i0[1:] + 2 + 2 * pad[1:])) - 2, 1)
    for a in range(int(i0[0]), int(i1[0]), rows):
        lo = np.r_[a, i0[1:]] - 1                       # the samples c is needed at: lo..hi
        hi = np.r_[min(a + rows, int(i1[0])), i1[1:]]
        inner = tuple(slice(p, p + m + 1) for p, m in zip(pad, hi - lo))
        out = []
        for base, frac, weight in sorted_sets:
            p0 = np.searchsorted(base[:, 0], lo[0] - omax[0], side="left")
            p1 = np.searchsorted(base[:, 0], hi[0] - omin[0], side="right")
            b = base[p0:p1]
            near = np.all((b + omax >= lo) & (b + omin <= hi), axis=1)
            c = np.zeros(hi - lo + 1 + 2 * pad)
            if np.any(near):
                _splat(c, lo - pad, b[near], frac[p0:p1][near], weight[p0:p1][near], off, s,
                       sim.kernel, sim.h)
            out.append(c[inner])
        yield out


def _sample_range(sim: Simulation, x: np.ndarray, lower: np.ndarray, s: np.ndarray,
                  n: np.ndarray) -> tuple:
    """This rank's sample range: its own box, within ``rc`` of the points ``x``."""
    r = sim.comm.rank
    i0 = np.maximum(_first_sample(sim.dec.lo[r], lower, s, n),
                    _first_sample(x.min(axis=0) - sim.rc, lower, s, n))
    i1 = np.minimum(_first_sample(sim.dec.hi[r], lower, s, n),
                    _first_sample(x.max(axis=0) + sim.rc, lower, s, n))
    return i0, i1


def liquid_area(sim: Simulation) -> float:
    """The liquid's area (volume in 3D): the measure of ``{x : c(x) >= 1/2}``,
    ``c(x) = sum_{b liquid} V_b W(|x - x_b|, h) / sigma0``, ``V_b = m_b / rho_b``, ``sigma0``
    the full-lattice Shepard sum (``sim.lc_liq``). ``c`` is 1 inside the liquid and crosses
    1/2 about half a spacing past a flat lattice's last row, so this is the area inside the
    liquid's outline: it grows when the liquid spreads, whatever its particles' volumes.

    Cost, one rank: on planar_rp_1000 0.9 of a time step at dx 0.1 (8 ms against 9 ms) and
    at dx 0.05 (24 ms against 28 ms); on a 3D liquid layer of 2000 particles 8 steps
    (0.57 s against 0.07 s: 64 samples per particle volume, ~6000 in a kernel support)."""
    from mpi4py import MPI
    parts = sim.parts
    liq = parts.phase[:parts.n] == LIQUID
    x = parts.x[:parts.n][liq]
    lower, s, n = _sample_grid(sim)
    total = 0.0
    if len(x):
        i0, i1 = _sample_range(sim, x, lower, s, n)
        weight = parts.m[:parts.n][liq] / parts.rho[:parts.n][liq] / sim.lc_liq["sigma0"]
        for (c,) in _slabs([(x, weight)], i0, i1, lower, s, sim):
            total += float(np.sum(_inside_fraction(c)))
    return float(sim.comm.allreduce(total, MPI.SUM)) * float(np.prod(s))


def body_outline(sim: Simulation, phase: int) -> tuple[float, float]:
    """The area (volume in 3D) and the perimeter (2D; NaN in 3D) of the outline of ``phase``
    (GAS or LIQUID) against the other fluid: ``c = S_phase / (S_gas + S_liquid)``,
    ``S_k(x) = sum_{b in k} V_b W(|x - x_b|, h)`` (0 where no fluid reaches, e.g. inside a
    wall), so the outline ``c = 1/2`` lies midway between the two phases' last rows whatever
    their spacings and densities. Collective."""
    from mpi4py import MPI
    parts = sim.parts
    ph = parts.phase[:parts.n]
    fluid = (ph == GAS) | (ph == LIQUID)
    body = ph == phase
    vol = parts.m[:parts.n] / parts.rho[:parts.n]
    lower, s, n = _sample_grid(sim)
    area = length = 0.0
    if np.any(body):
        i0, i1 = _sample_range(sim, parts.x[:parts.n][body], lower, s, n)
        sets = [(parts.x[:parts.n][body], vol[body]), (parts.x[:parts.n][fluid], vol[fluid])]
        floor = _NO_FLUID * sim.lc_liq["sigma0"]
        for num, den in _slabs(sets, i0, i1, lower, s, sim):
            c = np.divide(num, den, out=np.zeros_like(num), where=den > floor)
            area += float(np.sum(_inside_fraction(c)))
            if sim.dim == 2:
                length += _contour_length(c, s)
    area, length = sim.comm.allreduce(np.array([area, length]), MPI.SUM)
    return float(area) * float(np.prod(s)), float(length) if sim.dim == 2 else math.nan
