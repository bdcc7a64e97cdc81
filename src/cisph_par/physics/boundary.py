"""Ghost values at the liquid's two Dirichlet boundaries: the gas interface and the free surface.

Why: with the gas pressures taken at the gas particles' own positions, and the missing kernel
support at the free surface taken at ``P_inf``, the liquid's pressure field is flat beyond both
boundaries. The PPE then places its Dirichlet data up to a kernel radius too far out, and the
eq. 6 gradient in the boundary rows smooths a kinked field: the planar slab feels less than the
force ``(P_B - P_inf)`` per area, a first-order deficit that slows its oscillation
(docs/validation.md, "Ghost values against the penalty boundary" and "Planar ring-down"). The
remedy is the ghost-fluid idea (Fedkiw et al. 1999, Gibou et al. 2002) in SPH form: a
neighbour ``b`` beyond a boundary at distance ``d_a`` from ``a`` (along the normal ``n_a``,
with ``s_b = n_a . (r_b - r_a) > d_a``) is given the value of the liquid's own field
extrapolated linearly through the boundary value ``p_I``::

    p_ghost_b = p_a + (p_I - p_a) / theta_ab,      theta_ab = d_a / s_b  (<= 1).

A linear pressure field is then reproduced on the whole (ghost-completed) support, so the PPE's
Laplacian vanishes on it and the eq. 6 gradient returns its slope exactly (times ``m``).

- Gas neighbours exist: ``theta`` per pair, ``p_I`` the gas particle's pressure (less the
  capillary jump), in the PPE coefficient ``c_ab / theta`` and in the gradient.
- Free-surface neighbours do not exist: their sums over a flat half-space at distance ``d`` are
  tabulated once on the liquid's lattice (:func:`boundary_tables`), ``M(d) = sum V |W'| s / r``
  and ``Q(d) = sum V |W'| s^2 / r`` over the missing points. The PPE penalty becomes
  ``w_a = -(2/rho_L) M(d)/d`` (eq. 3's penalty term, ghost form) and eq. 6 gains
  ``(p_a - P_inf)(M(d) - Q(d)/d) n_a`` on top of its missing-neighbours-at-``P_inf`` sum.
- The distances come from kernel sums: the Shepard sum ``S_a = sum V W / sigma_0`` for the free
  surface and the liquid's own part of it for the gas interface, each inverted
  through the lattice's own half-space profile ``C(d)``, which makes ``d`` exact for a lattice
  row next to a flat boundary. The normals are the directions of the missing support
  (``-sum V grad W``, free surface) and of the gas (``sum_gas V grad W``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import GAS, LIQUID
from . import PairGeom
from ..pairloops import (carried_shepard, deep_gas_average, ghost_theta, liquid_support,
                         outermost_above, phase_share, shepard_sums)
from .numerics import scatter_reduce, scatter_sum, unit as _unit


@dataclass(frozen=True)
class BoundaryTables:
    """Flat-boundary profiles of a square lattice of spacing ``dx`` against the distance ``d``
    from a particle to the boundary: present Shepard fraction ``C``, missing moments ``M``, ``Q``
    and ``T`` (the tangential second moment ``sum V |W'| t^2 / r``, ``t`` one tangential
    coordinate)."""

    d: np.ndarray
    C: np.ndarray
    M: np.ndarray
    Q: np.ndarray
    d_max: float        # beyond it no support is missing
    T: np.ndarray = None

    def distance(self, shepard: np.ndarray) -> np.ndarray:
        """Invert ``C``: the distance to a flat boundary that gives this Shepard fraction."""
        return np.interp(shepard, self.C, self.d, right=self.d_max)

    def moments(self, d: np.ndarray) -> tuple:
        return (np.interp(d, self.d, self.M, right=0.0), np.interp(d, self.d, self.Q, right=0.0))

    def tangential(self, d: np.ndarray) -> np.ndarray:
        return np.interp(d, self.d, self.T, right=0.0)


def boundary_tables(kernel, h: float, dx: float, dim: int, n: int = 400) -> BoundaryTables:
    """Tabulate ``C(d)``, ``M(d)``, ``Q(d)`` by lattice sums, row by row along the normal.

    A row at ``s = k dx`` stands for the cell ``[(k - 1/2) dx, (k + 1/2) dx]``; a boundary at ``d``
    removes the fraction ``clip(k + 1/2 - d/dx, 0, 1)`` of it. At ``d = (k + 1/2) dx`` (a lattice
    row next to a flat boundary) the tables are the exact lattice sums; between, linear.
    """
    rc = kernel.support * h
    K = int(math.ceil(rc / dx))
    ax = np.arange(-K, K + 1)
    pts = np.stack(np.meshgrid(*[ax] * dim, indexing="ij"), axis=-1).reshape(-1, dim) * dx
    r = np.sqrt(np.sum(pts ** 2, axis=1))
    w, dw = kernel.w_dwdr(r, h)
    vol = dx ** dim
    with np.errstate(invalid="ignore", divide="ignore"):
        a1 = np.where(r > 0, vol * np.abs(dw) / r, 0.0)
    s = pts[:, -1]
    k = np.rint(s / dx).astype(int) + K
    row_w = np.bincount(k, weights=vol * w, minlength=2 * K + 1)
    row_m = np.bincount(k, weights=a1 * s, minlength=2 * K + 1)
    row_q = np.bincount(k, weights=a1 * s * s, minlength=2 * K + 1)
    row_t = np.bincount(k, weights=a1 * pts[:, 0] ** 2, minlength=2 * K + 1)
    kk = np.arange(-K, K + 1)
    last = int(kk[row_w > 0].max())
    d_max = (last + 0.5) * dx
    # the tables are piecewise linear with kinks at the half-integer rows: keep those exactly
    d = np.union1d(np.linspace(0.0, d_max, n), (np.arange(last + 1) + 0.5) * dx)
    frac = np.clip(kk[None, :] + 0.5 - d[:, None] / dx, 0.0, 1.0)   # missing fraction per row
    C = ((1.0 - frac) @ row_w) / row_w.sum()
    return BoundaryTables(d, C, frac @ row_m, frac @ row_q, d_max, frac @ row_t)


@dataclass
class LiquidBoundary:
    """Per-step ghost data: ``theta`` per pair (1 off the gas interface), and per owned particle
    the free-surface penalty weight ``w_pen`` (``sum V |F|`` units, as ``g_full - sum V |F|``),
    the rows whose gradient is corrected (every liquid row) and the free surface's missing
    support for that gradient."""

    theta: np.ndarray
    w_pen: np.ndarray
    corrected: np.ndarray = None   # owned rows whose eq. 6 gradient is corrected
    # the free surface's missing support for the corrected gradient: the ghost values' sum
    # ``(Q/d) n`` (times ``P_inf - p_a``) and its moment matrix ``Q n n + T (I - n n)``, each
    # times the gate's ramp
    miss_vec: np.ndarray = None
    miss_mat: np.ndarray = None


# Shepard fractions between which the free-surface ghost term is blended in. Why a gate: the
# half-space tables turn a Shepard deficit into a distance, and in a disordered bulk a 1% deficit
# would read as a boundary 1.5 spacings away. Only rows with a real surface (the top row of a
# flat lattice has 0.785, the next 0.995) get the ghost term; the rest keep eq. 6's missing
# neighbours at P_inf, which for the second row differs from the ghost value by 2% of its force.
GATE = (0.94, 0.98)


def surface_distance(q, n_fs: np.ndarray, dx: float) -> np.ndarray:
    """A particle's distance to the free surface from the particles themselves: half a
    spacing beyond the outermost neighbour above it along the normal ``n_fs``
    (``dx/2 + max s_b`` over the liquid neighbours with ``s_b = n . (r_b - r_a) > dx/2`` and
    a tangential offset under ``dx``; ``dx/2`` when none is above).

    Why: the Shepard sum's distance is exact for a lattice row next to a flat surface but
    reads a single particle moved out of the surface as closer to it, so its pressure drops
    and the liquid under it pushes it further out (docs/validation.md, section 16); the
    surface is where the outermost particles are, half a spacing beyond them."""
    g = q.geom
    return 0.5 * dx + outermost_above(q.idx, g.i, g.phj, LIQUID, g.rij, g.w, n_fs, dx, q.n)


def liquid_boundary(g: PairGeom, vol: np.ndarray, w0: float, sigma0: float, g_full: float,
                    tables: BoundaryTables, dx: float, floor: float = 0.25) -> LiquidBoundary:
    """Distances, normals and ghost weights for the owned liquid rows (zeros elsewhere).

    ``floor`` bounds ``theta`` and ``d/dx`` from below, so that a particle that comes very close
    to a boundary does not get an unbounded coefficient (the ghost-fluid method's usual guard).
    """
    n = g.n_owned
    q = g.subset(LIQUID)
    self_w = vol[:n] * w0
    total, own, to_gas, to_fs, geo_sum = liquid_support(q.idx, g.i, g.j, g.phj, GAS, vol, g.w,
                                                        g.gradw, g.F, n)
    total += self_w
    # the liquid's own share of a full kernel sum: the interface then sits half a spacing past
    # the liquid's last row whatever the gas's compression (the share of the present sum moves
    # it with the gas's lattice: docs/validation.md, "Ghost values against the penalty boundary")
    colour = (own + self_w) / sigma0
    n_gas, _ = _unit(to_gas)
    n_fs, _ = _unit(to_fs)
    d_gas = np.maximum(tables.distance(colour), floor * dx)
    # the particles themselves bound the free surface: a row with no liquid above it is half
    # a spacing below it, however the Shepard sum reads (docs/method.md, "Walls for the liquid")
    d_fs = np.minimum(np.maximum(tables.distance(total / sigma0), floor * dx),
                      surface_distance(q, n_fs, dx))
    # theta per liquid-gas pair: the gas particle's normal distance beyond the interface
    th = ghost_theta(q.idx, g.i, g.phj, GAS, g.rij, n_gas, d_gas, floor, len(g.i))
    M, Q = tables.moments(d_fs)
    liq = np.zeros(n, bool)
    liq[q.i] = True
    ramp = np.where(liq, np.clip((GATE[1] - total / sigma0) / (GATE[1] - GATE[0]), 0.0, 1.0),
                    0.0)
    geo = np.maximum(g_full - geo_sum, 0.0)
    w_pen = ramp * M / d_fs + (1.0 - ramp) * geo
    # every liquid row takes the corrected gradient (pressure.corrected_gradient), its missing
    # free-surface support completed by the ghost values' tabulated sums
    T = tables.tangential(d_fs)
    nn = n_fs[:, :, None] * n_fs[:, None, :]
    eye = np.eye(n_fs.shape[1])[None]
    miss_mat = ramp[:, None, None] * (Q[:, None, None] * nn + T[:, None, None] * (eye - nn))
    miss_vec = (ramp * Q / d_fs)[:, None] * n_fs
    return LiquidBoundary(th, w_pen, liq, miss_vec, miss_mat)


def carried_average(q, use: np.ndarray, vol: np.ndarray, p: np.ndarray, rho, body) -> tuple:
    """``(num, den)`` per owned row of the Shepard average ``sum V_b W_ab p_b / sum V_b W_ab`` of
    the neighbours' pressures over the pairs of the subset ``q`` (a
    :class:`~cisph_par.physics.PairSubset`) where ``use`` holds, each ``p_b`` carried to the
    row's position along the hydrostatic gradient of a body force ``body``
    (``p_b + rho_b body . r_ab``; ``p_b`` itself without one). Why carried: the interface row,
    the bulk band and the walls average gas pressures from a few spacings away, and under
    gravity those differ from the row's own by the gas's weight; carried, a gas at rest in
    hydrostatic balance is seen at its exact pressure."""
    g = q.geom
    if body is not None and rho is None:
        raise ValueError("carried_average: a body force needs the densities `rho`")
    body = np.zeros(g.rij.shape[1]) if body is None else np.asarray(body, float)
    rho = p if rho is None else rho          # multiplied by a zero body force then
    return carried_shepard(q.idx, g.i, g.j, use, vol, g.w, p, rho, g.rij, body, q.n)


def interface_gas_pressure(g: PairGeom, vol: np.ndarray, p: np.ndarray, dx: float,
                           share: float = 0.1, rho=None, body=None) -> np.ndarray:
    """The gas pressure the liquid sees, per owned row: ``p`` except on the gas row next to the
    liquid, which gets the Shepard average of its deeper gas neighbours' pressures::

        p_a <- sum_b V_b W_ab p_b / sum_b V_b W_ab,   b gas with n_a . (r_b - r_a) < -dx/2,

    ``n_a`` the direction of the liquid. Why: that row's summation density is the one sum with a
    kernel cut by the interface, so it follows the gas's compression less than the rows behind
    it (docs/validation.md, "The interface row and the bulk band"), and the liquid's PPE weighs
    it most. The row is the gas particles whose kernel sum is more than ``share`` liquid (0.2
    on a flat lattice, the next row 0.005). The average is of zeroth order: in a gas with a
    pressure gradient ``G`` it is off by about ``G * 1.5 dx``, which the light gas (at most
    10:1 here) keeps small; the hydrostatic part of ``G`` under a body force ``body`` (with the
    densities ``rho``) is carried exactly (:func:`carried_average`).
    """
    q = g.subset(GAS)
    if body is not None and rho is None:
        raise ValueError("interface_gas_pressure: a body force needs the densities `rho`")
    body = np.zeros(g.rij.shape[1]) if body is None else np.asarray(body, float)
    done, avg = deep_gas_average(q.idx, g.i, g.j, g.phj, LIQUID, GAS, vol, g.w, g.gradw, g.rij,
                                 p, p if rho is None else rho, body, share, dx, g.n_owned)
    out = p[:g.n_owned].copy()
    out[done] = avg[done]
    return out


def bulk_gas_pressure(g: PairGeom, vol: np.ndarray, p: np.ndarray, exchange,
                      share: float = 1e-3, rho=None, body=None) -> np.ndarray:
    """Gas pressures with the band next to the liquid given the pressure of the gas behind it
    (``solver.interface_row = "bulk"``), per owned row.

    The band is two layers deep: ``near`` (gas with liquid in reach, more than ``share`` of its
    kernel sum) and ``next`` (gas with a ``near`` particle in reach). ``next`` takes the
    Shepard average of its gas neighbours outside both; then ``near`` that of its ``next``
    neighbours' new values. Why: under the symmetric eq. 1 with its background pressure, the
    gas rows next to another phase's lattice settle with pressures off the bulk by a fixed
    fraction of the compression, and the liquid, which reads them as its Dirichlet values,
    then feels a gas too stiff at every resolution (docs/validation.md, "The interface row and
    the bulk band"). The bulk's own error (the rows at the wall and the interface hold their
    volume) falls with ``dx``. The average is of zeroth order: in a gas with a pressure
    gradient ``G`` it is off by about ``G`` times 4-5 spacings, which falls with ``dx`` too;
    the hydrostatic part of ``G`` under a body force ``body`` is carried exactly (densities
    ``rho``; :func:`carried_average`).

    ``exchange``: owned-row values -> owned + ghost rows (a halo refresh); three per call.
    """
    n = g.n_owned
    q = g.subset(GAS)
    gas_j = q.phj == GAS
    is_gas = np.zeros(n, bool)
    is_gas[q.i] = True
    liq, total = phase_share(q.idx, g.i, g.j, g.phj, LIQUID, vol, g.w, n)
    near = is_gas & (liq / np.maximum(total, 1e-300) > share)
    near_all = exchange(near.astype(float)) > 0.5
    nxt = is_gas & ~near & (np.bincount(q.i[gas_j & near_all[q.j]], minlength=n) > 0)
    nxt_all = exchange(nxt.astype(float)) > 0.5
    out = p[:n].copy()
    far = gas_j & ~near_all[q.j] & ~nxt_all[q.j]
    psum, wsum = carried_average(q, far, vol, p, rho, body)
    use = nxt & (wsum > 0)
    out[use] = psum[use] / wsum[use]
    p_all = exchange(out)
    src = gas_j & nxt_all[q.j]
    psum, wsum = carried_average(q, src, vol, p_all, rho, body)
    use = near & (wsum > 0)
    out[use] = psum[use] / wsum[use]
    return out


def interface_distance(g: PairGeom, vol: np.ndarray, w0: float, tables: BoundaryTables,
                       dx: float, floor: float = 0.25) -> np.ndarray:
    """Each owned particle's distance to the gas-liquid interface, from its own phase's share of
    the kernel sum (walls count with the gas) through the lattice profile ``C(d)``; ``d_max``
    where the other phase is out of reach."""
    n = g.n_owned
    self_w = vol[:n] * w0
    # a liquid row in no pair reads 1 either way: the row phases of the pairs will do
    liq_i = g.row_phase(len(vol))[:n] == LIQUID
    liq, total = phase_share(g.subset(None).idx, g.i, g.j, g.phj, LIQUID, vol, g.w, n)
    liq_share = (liq + np.where(liq_i, self_w, 0.0)) / (total + self_w)
    own = np.where(liq_i, liq_share, 1.0 - liq_share)
    return np.maximum(tables.distance(own), floor * dx)


def curvature_at_interface(kappa: np.ndarray, d: np.ndarray, gas_side: np.ndarray,
                           dim: int) -> np.ndarray:
    """Carry a particle's curvature to the interface point its ghost values refer to: a gas
    particle a distance ``d`` inside a bubble of radius ``R`` measures ``(dim-1)/(R - d)``, a
    liquid one ``(dim-1)/(R + d)``; the Young–Laplace jump belongs at ``R``::

        kappa_I = kappa / (1 + s kappa d / (dim - 1)),   s = +1 gas side, -1 liquid side.

    Why: uncarried, the gas row's curvature is that of a circle ``d`` smaller, and the jump it
    carries is too large by about ``d/R`` (docs/validation.md, "Smoothing the jump model's
    curvature")."""
    s = np.where(gas_side, 1.0, -1.0)
    return kappa / np.maximum(1.0 + s * kappa * d / (dim - 1), 0.5)


def interface_average(g: PairGeom, values: np.ndarray, near: np.ndarray, w0: float) -> np.ndarray:
    """Shepard average over the particles ``near`` the interface (owned + ghost masks/values):
    ``sum_b W_ab near_b v_b / sum_b W_ab near_b`` with ``a`` itself included; 0 where no such
    particle is in reach. The jump model uses it to give every particle the curvature of the
    rows right at the interface (the next rows' estimates are filtered and carried further)."""
    n = g.n_owned
    num, den = shepard_sums(g.i, g.j, np.ones(len(near), bool), near, g.w, values, n)
    num += w0 * near[:n] * values[:n]
    den += w0 * near[:n]
    return np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)
