"""Solid walls: layers of fixed (or rigidly moving) particles, for the gas and for the liquid.

- To the gas a wall's pressure is a Shepard average of the gas next to it
  (:class:`WallPressure`), carried along the gas's hydrostatic gradient under gravity.
- To the liquid a wall particle is an unknown of the PPE (:class:`LiquidWall`) whose row is the
  wall condition, Neumann in the wall's normal (:func:`wall_rows`); the liquid's divergence
  counts the wall's velocity, so no liquid crosses it.
"""
from __future__ import annotations

import numpy as np

from .. import GAS, LIQUID, WALL
from . import PairGeom
from .boundary import carried_average
from .model import Model
from .numerics import inv_small, scatter_sum


def wall_pressure(g: PairGeom, p: np.ndarray, fallback: float, rho=None,
                  body=None, rows: int | None = WALL) -> np.ndarray:
    """``p_w = sum_{b gas} p_b W_wb / sum_{b gas} W_wb`` for each owned particle (use wall rows),
    each ``p_b`` carried to the wall's height along a body force's hydrostatic gradient
    (``p_b + rho_b body . r_wb``) when there is one.

    Wall rows with no gas within reach get ``fallback``; they take part in no gas sum.
    ``rows``: the phase whose rows are averaged (None: every row); the others get ``fallback``.
    """
    q = g.subset(rows)
    num, den = carried_average(q, q.phj == GAS, np.ones(len(p)), p, rho, body)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), fallback)


class WallPressure(Model):
    """The wall's pressure for the gas, from the gas it bounds (:func:`wall_pressure`), each
    step after the gas law and the interface row; walls with no gas in reach take ``P_inf(t)``.

    Why a Shepard average: the symmetric eq. 1 then sees no pressure jump at the wall, so a gas
    at rest stays at rest against it (the walls are layers of fixed particles); under gravity
    each gas value is carried to the wall's height, so a stratified gas at rest sees its own
    hydrostatic pressure in the wall."""

    name = "wall pressure"
    substep = True
    sends = {"state": ("p",)}

    def state(self, sim, st) -> None:
        parts, n = sim.parts, sim.parts.n_owned
        wall = parts.phase[:n] == WALL
        pw = wall_pressure(st.g, parts.p, sim.p_inf.scalar(st.t), parts.rho, sim.body_force)
        parts.p[:n][wall] = pw[wall]


# The fluid-side share of a wall point's kernel (liquid + gas) over which its volume counts
# for the liquid, from none to all. Why a ramp: a wall point beside the ambient (above a free
# surface) stands for nothing the liquid has; counted, it fills the free surface's missing
# support in the corner rows and its extrapolated value feeds back on the surface rows.
PRESENCE = (0.25, 0.75)


def wall_presence(g: PairGeom, vol: np.ndarray, is_wall: np.ndarray, w0: float,
                  sigma0: float) -> np.ndarray:
    """The volumes as the liquid counts them (owned rows): a wall particle's ``V`` times the
    ramp :data:`PRESENCE` of ``phi_w = sum_{b fluid} V_b W_wb / (sigma0 - V_w W(0) - sum_{b wall}
    V_b W_wb)``, the share of the wall point's fluid side that the liquid and the gas fill
    (1 next to a full fluid, about 1/2 level with a free surface, 0 above it); others as
    they are. A wall point beside the gas keeps its volume: its extrapolated liquid value
    stands in for the liquid's field continued across the interface, as the ghost values do."""
    n = g.n_owned
    vw = vol[g.j] * g.w
    wall_j = g.pairs(None, WALL)
    fluid = g.sum(np.where(wall_j, 0.0, vw))
    side = sigma0 - vol[:n] * w0 - g.sum(np.where(wall_j, vw, 0.0))
    # a wall point with no fluid side at all (deep in the wall) keeps its volume; a small side
    # is still told right, so a deep point above a free surface drops out like the first layer
    phi = np.where(side > 1e-9 * sigma0, fluid / np.maximum(side, 1e-300), 1.0)
    ramp = np.clip((phi - PRESENCE[0]) / (PRESENCE[1] - PRESENCE[0]), 0.0, 1.0)
    return np.where(is_wall, vol[:n] * ramp, vol[:n])


def wall_weights(g: PairGeom, normal: np.ndarray, rows: np.ndarray):
    """Per (wall, liquid) pair of the owned wall ``rows``: the weights ``alpha_wf`` of the wall
    condition, Shepard weights made exact for a field linear along the wall's tangent::

        alpha_wf = a_w W_wf (1 - beta_w . P_w d_wf),   d_wf = r_f - r_w,  P_w = I - n_w n_w^T,
        S2 beta_w = S1,  S1 = sum_f W P d,  S2 = sum_f W (P d)(P d)^T + S0 n n^T,
        a_w = 1 / (S0 - beta_w . S1),  S0 = sum_f W,

    so that ``sum_f alpha = 1`` and ``sum_f alpha P d = 0``. Where that is ill-conditioned
    (``S0 - beta . S1 < S0 / 10``: the liquid next to the wall point is one row, or one point)
    the plain Shepard weights are used. Returns ``(pair index, alpha, S0 per owned row)``.

    Why tangentially exact: next to a free surface or an interface meeting the wall, the
    liquid next to a wall point lies on one side of it along the wall, and a Shepard average
    then reads the liquid's pressure a spacing or more away, an error of the pressure's
    tangential gradient times that offset; along the normal the wall condition supplies the
    gradient."""
    n, dim = g.n_owned, g.rij.shape[1]
    sel = np.flatnonzero(g.pairs(WALL, LIQUID) & rows[g.i])
    i, w = g.i[sel], g.w[sel]
    nv = normal[i]
    d = -g.rij[sel]
    pd = d - np.einsum("pk,pk->p", d, nv)[:, None] * nv
    S0 = scatter_sum(i, w, n)
    S1 = scatter_sum(i, w[:, None] * pd, n)
    S2 = scatter_sum(i, (w[:, None, None] * pd[:, :, None] * pd[:, None, :]).reshape(-1, dim * dim),
                     n).reshape(n, dim, dim)
    S2 = S2 + S0[:, None, None] * normal[:n, :, None] * normal[:n, None, :]
    live = S0 > 0
    beta = np.zeros((n, dim))
    with np.errstate(divide="ignore", invalid="ignore"):
        beta[live] = np.einsum("akl,al->ak", inv_small(S2[live]), S1[live])
        det = S0 - np.einsum("ak,ak->a", beta, S1)
    ok = live & np.isfinite(det) & (det > 0.1 * S0)
    beta[~ok] = 0.0
    a = np.where(ok, 1.0 / np.where(ok, det, 1.0), 1.0 / np.maximum(S0, 1e-300))
    alpha = a[i] * w * (1.0 - np.einsum("pk,pk->p", beta[i], pd))
    return sel, alpha, S0


def wall_rows(g: PairGeom, row: np.ndarray, p_inf: float, rho_l: float, ustar: np.ndarray,
              dt: float, scale: float, normal: np.ndarray, rows: np.ndarray):
    """The PPE rows of the owned wall particles ``rows`` (indices, in row order), CSR
    ``(indptr, cols, vals, rhs)``: the projection's wall condition
    ``dp/dn = (rho_L / dt) (u* - u_w) . n`` (``u^{n+1} . n = u_w . n``; for a liquid at rest
    under gravity ``rho_L g . n``) as

        p_w - sum_f alpha_wf p_f = sum_f alpha_wf (rho_L / dt) ((u*_f - u_w) . n_w) (n_w . (r_w - r_f)),

    the wall particle's value carried from each liquid neighbour along the normal (Adami, Hu &
    Adams 2012, eq. 27, in its projection form), with the weights of :func:`wall_weights`,
    times ``scale`` (the liquid rows' diagonal, so the system is evenly scaled). A wall point
    whose liquid neighbours are all beyond the cut-off gets ``p_w = P_inf``.

    Why the flux is here and not in the divergence: the projection's wall condition can be
    put either in the Neumann data or, as a jump of ``u*`` to the wall's velocity, in the
    divergence of the rows next to the wall, not in both; here the liquid rows' divergence
    sums over the liquid only. Carried this way the wall values also give eq. 6 the exact
    hydrostatic gradient in the rows next to the wall."""
    n = g.n_owned
    mask = np.zeros(n, bool)
    mask[rows] = True
    sel, alpha, S0 = wall_weights(g, normal, mask)
    i, j = g.i[sel], g.j[sel]
    # ustar of a wall is its velocity; the flux is the normal one only: carried along the
    # whole separation, a liquid particle falling along a wall on its own (the Shepard
    # fallback) was held up by its wall's pressure as if it stood in a hydrostatic column
    nv = normal[i]
    carry = (rho_l / dt) * np.einsum("pk,pk->p", ustar[j] - ustar[i], nv) \
        * np.einsum("pk,pk->p", nv, g.rij[sel])
    rhs_all = scatter_sum(i, alpha * carry, n)
    empty = S0 <= 0.0
    rhs_all[empty] = p_inf
    nz = alpha != 0.0
    i, j, alpha = i[nz], j[nz], alpha[nz]
    cnt = np.bincount(i, minlength=n)[rows]
    indptr = np.zeros(len(rows) + 1, np.int64)
    np.cumsum(cnt + 1, out=indptr[1:])
    cols = np.empty(int(indptr[-1]), np.int64)
    vals = np.empty(int(indptr[-1]))
    start = indptr[:-1]
    cols[start], vals[start] = row[rows], scale
    offd = np.ones(len(cols), bool)
    offd[start] = False
    cols[offd], vals[offd] = row[j], -scale * alpha        # pairs come sorted by row
    return indptr, cols, vals, scale * rhs_all[rows]


class LiquidWall(Model):
    """Walls for the liquid (the pair ``(liquid, wall)``): every wall particle with liquid in
    reach is an unknown of the PPE, its row the wall condition (:func:`wall_rows`), and the
    liquid rows treat it as they treat a liquid neighbour in the Laplacian and in eq. 6 (with
    the solved wall pressure ``p_wl``), but not in the divergence of ``u*``: the wall's flux is
    in its row. The wall condition takes ``u*``, so :meth:`wall` runs inside the projection.

    Why an unknown and not a value from the last step: the wall's pressure then answers the
    liquid's in the same solve, as a mirror would, and the condition holds at every step."""

    name = "liquid wall"
    fields = (("p_wl", float, False),)

    def setup(self, sim) -> None:
        # the liquid rows' diagonal on a full lattice, (2 / rho_L) g_full: the wall rows are
        # scaled to it so that the PPE is evenly scaled
        self.scale = 2.0 * sim.lc_liq["g_full"] / sim.liq.rho

    def boundary(self, sim, st) -> None:
        if not sim.wet:         # no wall touches the liquid on any rank: nothing to do
            return
        parts = sim.parts
        vol = wall_presence(st.g, st.vol, parts.phase[:parts.n_owned] == WALL, sim.w0,
                            sim.lc_liq["sigma0"])
        st.vol_liq = sim.exchange(vol[:sim.parts.n_owned])

    def wall(self, sim, st) -> None:
        """The wall rows of this step, once ``u*`` is known (called by the projection)."""
        if not sim.wet:
            return
        st.wall_rows = wall_rows(st.g, sim.parts.f["row"], sim.p_inf.scalar(st.t + st.dt),
                                 sim.liq.rho, sim.parts.f["ustar"], st.dt, self.scale,
                                 sim.parts.f["wall_n"], sim.wall_rows)
