"""The penalty PPE (eqs. 3-4) as local CSR rows over the owned liquid particles.

Row ``a`` (sign fixed to a positive diagonal, ``A = -L``)::

    sum_b c_ab (p_a - p_b) + w_a (p_a - P_inf) = div(u*)_a / dt,   then times -1,
    c_ab = 2 V_b F_ab / rho_L   (F_ab < 0),
    w_a  = -(2 / rho_L) max(g_full - sum_b V_b |F_ab|, 0),
    div(u*)_a = -sum_{b liquid} V_b u*_ab . grad_a W_ab.

Liquid neighbours are unknowns; gas (and wall) neighbours are known, Dirichlet, values.
Departures from the paper, each argued in docs/method.md: eq. 3's right side has the wrong sign
under our ``r_ab``/``u_ab`` convention; its ``kappa`` minus the density-weighted sum is not zero
next to the gas (docs/validation.md, "Ghost values against the penalty boundary"), so the
penalty here is the *geometric* missing support, which vanishes wherever the support is full;
and the pair weight uses the liquid's own density, ``2/rho_L`` instead of
``4/(rho_a + rho_b)``, because the liquid's velocity update is ``-grad p / rho_L`` on both
sides of every pair, and the projection must match it.
"""
from __future__ import annotations

import numpy as np

from .. import LIQUID, WALL
from . import PairGeom
from .model import Model


def assemble_rows(g: PairGeom, row: np.ndarray, vol: np.ndarray,
                  ustar: np.ndarray, p: np.ndarray, rho_l: float, g_full: float,
                  p_inf: float, dt: float, liq_rows: np.ndarray, pairs_liq: np.ndarray | None,
                  target_div=None, ghost=None, wall_unknown: bool = False, memory=None,
                  corrected=None):
    """Return ``(indptr, cols, vals, rhs)`` for the owned liquid rows ``liq_rows``.

    ``target_div`` (per liquid row, optional) is a divergence the new velocity should have
    instead of 0: the number-density relaxation of :func:`density_relaxation`.

    ``pairs_liq`` selects the pairs whose ``i`` is an owned liquid particle (sorted by ``i``;
    None: all of them, shared with the step's other terms).
    Every liquid neighbour in the (skin-padded) list keeps its slot, with a zero value beyond
    the cut-off, so the sparsity pattern is fixed between neighbour rebuilds.

    ``ghost`` (a :class:`~.boundary.LiquidBoundary`, optional): ghost-fluid boundary values. A gas
    neighbour's coefficient becomes ``c_ab / theta_ab`` (its value sits at the interface, not at
    the particle) and the penalty weight is the ghost form ``M(d)/d`` next to the free surface.

    ``memory`` (optional, ``(u^n, beta)``, ``beta`` per row from :func:`memory_rows`): the
    projection keeps that share of ``u^n``'s divergence, so that
    ``div(u^{n+1}) = beta div(u^n) + (1 - beta) target``: the source is
    ``div(u*) - beta div(u^n)`` and the target is taken times ``1 - beta``. The physical
    source ``div(u* - u^n) = dt div(a)`` enters in full; the divergence the velocity already
    carries is relaxed towards the target at the rate ``1 / tau_d``
    (:func:`divergence_memory`) instead of removed at every step. Why: the projection does
    not map its own output to zero divergence: its Laplacian ``L`` is not the divergence of
    the gradient ``G`` of eq. 6, so ``u^{n+1}`` keeps ``dt (L - div G) p``, and removing it
    again changes the velocity by ``G L^-1 (L - div G) p``, whatever ``dt`` is. Removed in
    full at every step, it takes a fixed share of the flow per step: at ten times the steps a
    forced sphere reached 0.56 of its first compression instead of all of it (docs/validation.md,
    section 23.4).

    ``wall_unknown``: wall neighbours are unknowns (their rows the wall condition,
    :func:`~.walls.wall_rows`, which carries the flux through the wall), in the Laplacian; the
    divergence sums over the liquid only.
    """
    from ..pairloops import laplacian_rows
    q = _liquid_pairs(g, pairs_liq)
    n_rows = len(liq_rows)
    pos = np.full(g.n_owned, -1, np.int64)
    pos[liq_rows] = np.arange(n_rows)
    if pairs_liq is not None and len(q.idx) and pos[q.i].min() < 0:
        raise ValueError("assemble_rows: `pairs_liq` has pairs of rows not in `liq_rows`")
    theta = ghost.theta if ghost is not None else np.ones(len(g.i))
    indptr, cols, vals, csum, known, geo = laplacian_rows(
        q.idx, g.i, g.j, g.phj, g.F, theta, vol, p, pos, row, n_rows, rho_l, LIQUID, WALL,
        wall_unknown)
    missing = ghost.w_pen[liq_rows] if ghost is not None else np.maximum(g_full - geo, 0.0)
    wpen = -(2.0 / rho_l) * missing
    div = projection_source(g, vol, ustar, liq_rows, pairs_liq, target_div, memory, corrected)
    # A p = b with A = -L:  -(csum + w) p_a + sum_liq c_ab p_b = -div/dt - sum_known c p_b - w P_inf
    rhs = -div / dt - known - wpen * p_inf
    # CSR: per row, the diagonal first, then its unknown neighbours
    cols[indptr[:-1]] = row[liq_rows]
    vals[indptr[:-1]] = -(csum + wpen)
    return indptr, cols, vals, rhs


def projection_source(g: PairGeom, vol: np.ndarray, u: np.ndarray, liq_rows: np.ndarray,
                      pairs_liq: np.ndarray | None, target_div=None, memory=None,
                      corrected=None) -> np.ndarray:
    """Per owned liquid row, the divergence the projection removes from ``u``:
    ``div(u) - beta div(u^n) - (1 - beta) target`` (:func:`assemble_rows`' ``memory`` and
    ``target_div``); of ``u*`` it is the PPE's source, of the projected velocity its defect.
    ``corrected`` (optional, per owned row ``m M_a^{-1}``, :func:`divergence_correction`):
    each pair's kernel gradient taken times its row's matrix."""
    from ..pairloops import divergence
    q, n = _liquid_pairs(g, pairs_liq), g.n_owned
    if corrected is None:       # the pair arrays in place
        pairs = (q.idx, g.i, g.j, g.phj, LIQUID, vol, g.gradw)
    else:                       # each pair's gradient times its row's matrix
        gw = np.einsum("pkl,pl->pk", corrected[q.i], q.gradw)
        pairs = (np.arange(len(q.idx)), q.i, q.j, q.phj, LIQUID, vol, gw)
    div = divergence(*pairs, np.ascontiguousarray(u), n)[liq_rows]
    if memory is not None and np.any(memory[1] > 0.0):
        beta = memory[1]
        div = div - beta * divergence(*pairs, np.ascontiguousarray(memory[0]), n)[liq_rows]
        if target_div is not None:
            target_div = (1.0 - beta) * target_div
    return div if target_div is None else div - target_div


def divergence_correction(g: PairGeom, vol: np.ndarray, pairs_liq: np.ndarray | None,
                          liq_rows: np.ndarray, moment: float, skip=None) -> np.ndarray:
    """Per owned row (n, d, d), ``m M_a^{-1}``: ``M_a`` the Bonet–Lok matrix over the row's
    liquid neighbours (:func:`~.numerics.correction_matrix`), ``m`` the lattice moment, so that
    on a full lattice it is the identity. Rows not in ``liq_rows``, rows in ``skip`` and rows
    whose ``M_a / m`` has an eigenvalue below 0.1 (a liquid particle with hardly any liquid
    along some direction) get the identity: the plain sum.

    Why: the liquid-only divergence ``-sum_b V_b u_ab . grad_a W_ab`` of a divergence-free
    field that is not uniform (the radial flow round a bubble, ``u ~ 1/r`` in 2D and
    ``1/r^2`` in 3D) is not zero where the support is cut (at the gas and at the free
    surface): it reads the flow's gradient times the missing support's first moment. The
    projection removes that false divergence at every step, a fixed share of the flow per
    step whatever ``dt`` is. With the matrix the sum reads every linear velocity field's
    divergence on the neighbours present (Bonet & Lok 1999) as the plain sum reads it on a
    full lattice, ``m div(u)``, which the pressure gradient's ``1/m`` pairs with. Used with
    ``[solver] divergence = "corrected"``, an option: the default is the plain sum, which did
    better at the validated resolutions (docs/validation.md, section 23.5)."""
    from .numerics import correction_matrix, inv_small
    q = _liquid_pairs(g, pairs_liq)
    i, j = q.i, q.j
    liq = q.phj == LIQUID
    vg = vol[j[liq]][:, None] * q.gradw[liq]
    n, dim = g.n_owned, g.rij.shape[1]
    M = correction_matrix(i[liq], q.rij[liq], vg, n)[liq_rows] / moment
    # a half-space reads 1/2 in every direction; a row with far less liquid along one
    # direction would have its gradient blown up along it
    ok = np.linalg.eigvalsh(M)[:, 0] > 0.1 if len(M) else np.zeros(0, bool)
    if skip is not None:
        ok &= ~skip
    out = np.broadcast_to(np.eye(dim), (n, dim, dim)).copy()
    out[liq_rows[ok]] = inv_small(M[ok])
    return out


def _liquid_pairs(g: PairGeom, pairs_liq=None):
    """The pairs of the owned liquid rows (``pairs_liq``, a mask over ``g``'s pairs; None: those
    of the liquid's rows, shared with the other terms of the step)."""
    return g.subset(LIQUID) if pairs_liq is None else g.subset(mask=pairs_liq)


def divergence_memory(dt: float, tau_d: float) -> float:
    """``beta = max(1 - dt / tau_d, 0)`` (0 when ``tau_d = 0``): the fraction of ``div(u^n)`` a
    projection leaves to later steps, so that the rest is removed at the rate ``1 / tau_d``
    whatever ``dt`` is (:func:`assemble_rows`' ``memory``)."""
    return max(1.0 - dt / tau_d, 0.0) if tau_d > 0 else 0.0


def memory_rows(g: PairGeom, pairs_liq: np.ndarray | None, liq_rows: np.ndarray,
                beta: float) -> np.ndarray:
    """Per owned liquid row, the share ``beta`` of ``div(u^n)`` the projection keeps
    (:func:`assemble_rows`' ``memory``): ``beta`` everywhere but in the rows with a wall
    neighbour, which keep none.

    Why not next to a wall: there the wall condition (:func:`~.walls.wall_rows`) removes the
    normal velocity at every step through the Neumann data, and the rows' liquid-only
    divergence is the one-sided sum that pairs with it; kept over ``tau_d`` instead, the
    liquid next to the back wall of a dam break climbed it (docs/validation.md,
    section 23.4)."""
    keep = np.full(len(liq_rows), beta)
    if beta > 0.0:
        keep[wall_neighbour_rows(g, pairs_liq, liq_rows)] = 0.0
    return keep


def wall_neighbour_rows(g: PairGeom, pairs_liq: np.ndarray | None, liq_rows: np.ndarray) -> np.ndarray:
    """Per owned liquid row, whether a wall particle is in its (skin-padded) pair list: the
    rows whose liquid-only divergence pairs with the wall's rows (:func:`~.walls.wall_rows`),
    which keep the plain projection (:func:`memory_rows`, :func:`divergence_correction`)."""
    q = _liquid_pairs(g, pairs_liq)
    i = q.i[q.phj == WALL]
    return np.bincount(i, minlength=g.n_owned)[liq_rows] > 0


def liquid_number_density(g: PairGeom, w0: float, walls=None) -> np.ndarray:
    """``sigma_a = W(0) + sum_{b liquid} W_ab`` for every owned particle (liquid neighbours only,
    so it does not change when the gas next to the liquid compresses).

    ``walls`` (optional, ``(normal, tables, dx, sigma0)``): the walls count too, as a flat
    half-lattice at the particle's distance ``d`` from the wall surface,
    ``(sigma0 / V)(1 - C(d))`` (``C`` the lattice's half-space profile, ``d`` the smallest
    normal distance to a wall particle less ``dx/2``), so that a liquid particle pressed
    towards a wall reads as compressed and the relaxation pushes it back. Why not the wall
    particles' own sum: it changes with the particle's offset along the wall lattice, so a
    liquid sliding along a wall is pulled to and fro (docs/validation.md, section 16.4)."""
    sigma = w0 + g.sum(np.where(g.pairs(None, LIQUID), g.w, 0.0))
    if walls is None:
        return sigma
    normal, tables, dx, sigma0 = walls
    if tables is None:          # the penalty boundary has no half-space tables: the plain sum
        return sigma + g.sum(np.where(g.pairs(None, WALL), g.w, 0.0))
    lw = np.flatnonzero(g.pairs(None, WALL) & (g.w > 0))
    if not len(lw):
        return sigma
    s = np.einsum("pk,pk->p", normal[g.j[lw]], g.rij[lw])       # rij = r_a - r_w
    from .numerics import scatter_reduce
    d = scatter_reduce(np.minimum, g.i[lw], s, g.n_owned, np.inf)
    near = np.isfinite(d)
    frac = 1.0 - np.interp(np.maximum(d[near] - 0.5 * dx, 0.0), tables.d, tables.C)
    sigma[near] += frac * sigma0 / dx ** normal.shape[1]
    return sigma


def density_relaxation(sigma: np.ndarray, sigma0: np.ndarray, tau: float) -> np.ndarray:
    """Target divergence ``(sigma - sigma_0) / (sigma_0 tau)`` that pulls each liquid particle's
    number density back to its initial value over the time ``tau``.

    Why: the projection makes the velocity divergence-free but has no memory of positions, so
    round-off and interface errors accumulate as a slow drift, up to the liquid row next to the
    gas detaching from the rest (docs/validation.md, "Stability over two forcing periods").
    Where the liquid is compressed (``sigma > sigma_0``) the target is an outflow. Liquid-only
    sums make the reference valid at the gas interface and the free surface too, for as long
    as their shape holds (the planar slab; a bubble that stays round).
    """
    return (sigma - sigma0) / (sigma0 * tau)


class Relaxation(Model):
    """Number-density relaxation of the liquid (``[solver] relaxation_time``, ``tau``): the
    projection's target divergence :func:`density_relaxation`, against each liquid particle's
    own initial liquid-only number density ``sigma_ref``, kept in a field so that a restart
    carries it on."""

    name = "relaxation"
    fields = (("sigma_ref", float, False),)

    def __init__(self, tau: float) -> None:
        self.tau = tau

    def _walls(self, sim):
        if not sim.liquid_wall:
            return None
        return (sim.parts.f["wall_n"], sim.tables, sim.dx, sim.lc_liq["sigma0"])

    def start(self, sim) -> None:
        n = sim.parts.n_owned
        sim.parts.f["sigma_ref"][:n] = liquid_number_density(sim.geom(), sim.w0,
                                                             self._walls(sim))

    def target(self, sim, st) -> np.ndarray:
        rows = sim.liq_rows
        sigma = liquid_number_density(st.g, sim.w0, self._walls(sim))[rows]
        return density_relaxation(sigma, sim.parts.f["sigma_ref"][rows], self.tau)
