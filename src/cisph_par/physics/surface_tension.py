"""Surface tension at the gas–liquid interface: CSF (Brackbill et al. 1992, Morris 2000, as the
paper's section 3.3 uses it) and the density-ratio-robust model of Adami, Hu & Adams (2010).

Conventions (package docstring): ``r_ab = r_a - r_b``, ``grad_a W_ab = W'(r) r_ab / r`` (it
points from ``a`` towards ``b``), ``V_b = m_b / rho_b``. The colour is ``c = 1`` in the liquid
and ``0`` in the gas; walls take no part (their pairs are dropped, their force is 0).

Normal and curvature, with the sign pinned by the physics (not by a paper's notation):

    n_a     = (1/m) sum_b V_b (c_b - c_a) grad_a W_ab          (colour gradient = n delta_s)
    nhat_a  = n_a / |n_a|                    where |n_a| > eps / h  (Morris' filter), else 0
    kappa_a = div(nhat)_a                    (valid rows only, else 0)
    f_a     = -sigma kappa_a n_a             (force per unit volume), acceleration f_a / rho_a

``n`` points from the gas into the liquid, so a gas bubble of radius ``R`` has ``nhat = e_r``
and ``kappa = +1/R`` (2D; ``2/R`` in 3D), a liquid drop ``-1/R``. Brackbill writes
``kappa = -div(nhat)`` with ``nhat`` the gradient of the *gas* colour ``1 - c`` — the same
number. ``f = -sigma kappa n`` then points into the gas on both sides of a bubble's interface,
so the projection balances it with ``P_gas - P_liq = sigma kappa = sigma / R`` (Young–Laplace).
Across the interface ``int n . nhat ds = 1`` (the colour jump); ``m`` is the kernel's lattice
moment (docs/method.md), so dividing by it makes the discrete integral 1 instead of ``m``, and the
pressure jump exact at first order, as for the pressure gradient.

Divergence of ``nhat`` (curvature): the difference form with a Bonet–Lok correction built
over the *valid* neighbours only,

    G_a     = sum_b N_b V_b (nhat_b - nhat_a) (x) grad_a W_ab,
    M_a     = -sum_b N_b V_b (W'/r) r_ab (x) r_ab,    kappa_a = tr(G_a M_a^{-1}),

``N_b = 1`` where ``|n_b| > eps/h``. Morris (2000, eq. 20) instead normalises by the kernel sum
over valid neighbours; the matrix makes the divergence exact for any linear ``nhat`` even where
the band of valid normals truncates the support (the two forms compared: docs/validation.md,
"Smoothing the jump model's curvature"). Rows whose ``M_a`` is near singular (smallest
eigenvalue < 0.05 tr(M)/d) fall back to the reproducing form.

Curvature smoothing (:func:`smooth_curvature`, on for the body-force models): the staircase
of a lattice circle makes the raw ``kappa`` scatter by ~1/R from row to row; an
``|n|``-weighted kernel average over both sides of the interface reduces the scatter.

Parallel use: ``n`` is computed on owned rows, the curvature needs ``nhat`` on ghost rows too,
so a halo exchange of ``n`` sits between the two passes, and one of the raw ``kappa`` before
the smoothing pass (the ``exchange`` argument).
"""
from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from .. import LIQUID, WALL
from . import PairGeom, to_all_rows
from .model import Model
from .numerics import inv_small, scatter_sum, unit

EPS_FILTER = 0.01   # Morris (2000): normals with |n| <= eps/h are unreliable; dropped


def colour(phase: np.ndarray) -> np.ndarray:
    """Colour function ``c``: 1 for liquid, 0 for gas (and walls, which never enter a sum)."""
    return (np.asarray(phase) == LIQUID).astype(float)


def _fluid_pairs(g: PairGeom) -> np.ndarray:
    """Pairs between two fluid particles (liquid or gas); wall pairs drop out."""
    return ~g.pairs(WALL) & ~g.pairs(None, WALL)


def interface_normal(g: PairGeom, phase: np.ndarray, vol: np.ndarray,
                     moment: float | np.ndarray = 1.0) -> np.ndarray:
    """CSF normal ``n_a = (1/m) sum_b V_b (c_b - c_a) grad_a W_ab`` on the owned rows, (n_owned, d).

    Brackbill et al. (1992), Morris (2000, eq. 14): the smoothed colour gradient, ``n delta_s``
    with ``n`` from gas to liquid. Zero away from the interface; its integral across a flat
    interface is 1 after the division by the lattice moment ``m``. Walls get 0.
    """
    from ..pairloops import normal_sum
    n = normal_sum(g.i, g.j, colour(phase), phase != WALL, vol, g.gradw, g.n_owned)
    n /= np.reshape(np.asarray(moment, float), (-1, 1)) if np.ndim(moment) else float(moment)
    n[phase[:g.n_owned] == WALL] = 0.0
    return n


def curvature(g: PairGeom, normal: np.ndarray, vol: np.ndarray, h: float,
              eps: float = EPS_FILTER, method: str = "matrix") -> np.ndarray:
    """Curvature ``kappa_a = div(nhat)_a`` on the owned rows, 0 where ``|n_a| <= eps/h``.

    ``normal``: the CSF normal on *all* rows (owned + ghost), e.g. :func:`interface_normal`
    after a halo exchange. Only neighbours with a valid normal enter (Morris 2000).

    ``method = "matrix"`` (default): ``tr(G_a M_a^{-1})`` with the Bonet–Lok matrix over valid
    neighbours (module docstring), exact for linear ``nhat``. ``"reproducing"``: Adami, Hu &
    Adams (2010, eq. 20), ``d sum_b N_b V_b (nhat_b - nhat_a) . grad_a W_ab /
    sum_b N_b V_b r_ab |grad_a W_ab|``, the divergence normalised by that of the position
    vector over the same neighbours. Sign: ``+1/R`` for a gas bubble of radius ``R`` (2D).
    """
    n_own, dim = g.n_owned, g.rij.shape[1]
    nhat, valid = unit(normal, eps / h)       # Morris' filter: |n| > eps / h
    kappa = np.zeros(n_own)
    if method == "matrix":
        return _matrix_curvature(g, nhat, valid & (g.row_phase(len(valid)) != WALL), vol)
    # only the pairs of two valid rows enter: the interface band's, a small part of all pairs
    # in 3D (the others would add zeros)
    p = np.flatnonzero(valid[g.j] & valid[g.i] & _fluid_pairs(g))
    i, vj, gradw = g.i[p], vol[g.j[p]], g.gradw[p]
    dn = (nhat[g.j[p]] - nhat[i]) * vj[:, None]
    if method == "reproducing":
        num = scatter_sum(i, np.einsum("pk,pk->p", dn, gradw), n_own)
        den = scatter_sum(i, vj * g.r[p] * np.sqrt(np.einsum("pk,pk->p", gradw, gradw)), n_own)
        ok = valid[:n_own] & (den > 0)
        kappa[ok] = dim * num[ok] / den[ok]
        return kappa
    raise ValueError(f"curvature: unknown method '{method}'")


def _matrix_curvature(g: PairGeom, nhat: np.ndarray, ok: np.ndarray,
                      vol: np.ndarray) -> np.ndarray:
    """``tr(G_a M_a^{-1})`` over the pairs of two ``ok`` rows (:func:`curvature`), one compiled
    pass over the pairs; the matrices of the ``ok`` owned rows only are inverted."""
    from ..pairloops import curvature_sums
    n_own, dim = g.n_owned, g.rij.shape[1]
    G, M = curvature_sums(g.i, g.j, ok, nhat, vol, g.gradw, g.rij, n_own)
    kappa = np.zeros(n_own)
    valid = ok[:n_own]
    rows = np.flatnonzero(valid)
    eig = np.zeros(n_own)
    if len(rows):
        eig[rows] = np.linalg.eigvalsh(M[rows])[:, 0]
    good = valid & (eig > 0.05 * np.maximum(np.trace(M, axis1=1, axis2=2) / dim, 1e-300))
    Minv = np.zeros_like(M)
    Minv[good] = inv_small(M[good])
    # near-singular M (a valid row with few, e.g. collinear, valid neighbours): no matrix
    # inverse; the plain divergence normalised by tr(M)/d = sum N V r |W'| / d instead (the
    # reproducing form of Adami et al.)
    bad = valid[:n_own] & ~good
    kappa[good] = np.einsum("akl,alk->a", G[good], Minv[good])   # tr(G M^-1), M symmetric
    if bad.any():
        tr = np.trace(M[bad], axis1=1, axis2=2)
        kappa[bad] = np.where(tr > 0, np.trace(G[bad], axis1=1, axis2=2) * dim
                              / np.where(tr > 0, tr, 1.0), 0.0)
    return kappa


def smooth_curvature(g: PairGeom, kappa: np.ndarray, normal: np.ndarray, vol: np.ndarray,
                     h: float, w0: Optional[float] = None, eps: float = EPS_FILTER) -> np.ndarray:
    """``|n|``-weighted Shepard average of the curvature over valid rows, owned rows out:

        kbar_a = sum_b N_b V_b |n_b| kappa_b W_ab / sum_b N_b V_b |n_b| W_ab   (b = a included)

    ``kappa``, ``normal`` on all rows (owned + ghost). The lattice staircase makes the raw
    ``div(nhat)`` scatter by O(1/R) from row to row; the average reduces the scatter, and,
    since it spans both sides of the interface, puts the same ``~1/R`` on the gas and the
    liquid rows (each side alone is biased by ``1/r`` at its mean distance, low on the liquid
    side, which matters for :func:`adami_accel`, whose force sits on the liquid side at high
    ratios; docs/validation.md, "Smoothing the jump model's curvature"). ``w0 = W(0, h)`` adds
    the self term; ``None`` omits it.
    Invalid rows stay 0.
    """
    n_own = g.n_owned
    mag = np.sqrt(np.einsum("ak,ak->a", normal, normal))
    valid = mag > eps / h
    wk = vol * mag * valid
    from ..pairloops import shepard_sums
    num, den = shepard_sums(g.i, g.j, g.row_phase(len(wk)) != WALL, wk, g.w, kappa, n_own)
    if w0 is not None:
        num += w0 * wk[:n_own] * kappa[:n_own]
        den += w0 * wk[:n_own]
    ok = valid[:n_own] & (den > 0)
    out = np.zeros(n_own)
    out[ok] = num[ok] / den[ok]
    return out


def _kappa(g, n, vol, h, eps, exchange, method, smooth, w0):
    n_all = to_all_rows(g, n, exchange, "surface tension")
    kappa = curvature(g, n_all, vol, h, eps, method)
    if smooth:
        k_all = to_all_rows(g, kappa, exchange, "surface tension")
        kappa = smooth_curvature(g, k_all, n_all, vol, h, w0, eps)
    return kappa


def csf_accel(g: PairGeom, phase: np.ndarray, vol: np.ndarray, rho: np.ndarray, sigma: float,
              h: float, moment: float | np.ndarray = 1.0, eps: float = EPS_FILTER,
              exchange: Optional[Callable] = None, smooth: bool = True,
              w0: Optional[float] = None, method: str = "matrix", return_parts: bool = False):
    """CSF surface-tension acceleration ``f_a / rho_a = -sigma kappa_a n_a / rho_a`` (owned rows).

    Brackbill, Kothe & Zemach (1992); Morris (2000), the model of the paper's section 3.3.
    ``n`` from :func:`interface_normal` (divided by the lattice moment ``moment``), ``kappa``
    from :func:`curvature`; both phases feel it, walls get 0. At a high density ratio the gas
    side's ``f / rho_g`` is ``rho_L / rho_g`` times the liquid's: that is the weakness Adami's
    model (:func:`adami_accel`) removes. ``exchange`` maps an owned-row array (n_owned,) or
    (n_owned, d) to owned + ghost rows (a halo refresh; needed whenever the pair list holds
    ghosts; called once for ``n`` and, with ``smooth``, once for ``kappa``). ``method``: see
    :func:`curvature`; ``smooth``: :func:`smooth_curvature` (``w0 = W(0, h)`` for its self
    term). ``return_parts``: return ``(acc, n, kappa)`` (owned rows).
    """
    n = interface_normal(g, phase, vol, moment)
    kappa = _kappa(g, n, vol, h, eps, exchange, method, smooth, w0)
    f = -sigma * kappa[:, None] * n
    acc = f / rho[:g.n_owned, None]
    return (acc, n, kappa) if return_parts else acc


def adami_accel(g: PairGeom, phase: np.ndarray, vol: np.ndarray, rho: np.ndarray,
                sigma: float, h: float, moment: float | np.ndarray = 1.0,
                eps: float = EPS_FILTER, exchange: Optional[Callable] = None,
                smooth: bool = True, w0: Optional[float] = None, method: str = "matrix",
                return_parts: bool = False):
    """Adami, Hu & Adams (2010, J. Comput. Phys. 229, 5011): density-weighted CSF for large ratios.

    Colour gradient with the density-weighted inter-particle colour (their eqs. 11–12):

        grad C_a = (1/V_a) sum_b (V_a^2 + V_b^2) Ctilde_ab grad_a W_ab,
        Ctilde_ab = rho_a / (rho_a + rho_b)   for b in the other phase, 0 in the same phase,

    i.e. ``(rho_b C_a + rho_a C_b) / (rho_a + rho_b)`` with ``C`` the colour relative to ``a``'s
    phase. It points towards the other phase; here it is flipped to point from gas to liquid
    on both sides (``sign = 2c_a - 1``), the same unified normal as the CSF, which makes
    their ``phi_ab = -1`` across the interface unnecessary. Pairwise the two weights add to 1,
    so the total force is the CSF's; but a gas particle gets the fraction ``rho_g / (rho_L +
    rho_g)`` and a liquid particle the rest, so ``f / rho`` is the same on both sides of the
    interface (``~ sigma kappa delta / (rho_L + rho_g)``) instead of ``rho_L/rho_g`` times
    larger in the gas. The weighted gradient is divided by the lattice moment ``m``.

    Curvature: :func:`curvature` of the *unweighted* CSF normal's direction (the same
    direction; its magnitude is what Morris' filter needs — the weighted gas normal at 1000:1
    would fall below ``eps/h`` and leave the liquid rows with a one-sided divergence), then
    :func:`smooth_curvature` (``smooth``), which matters more here than for the CSF: at high
    ratios the force sits on the liquid rows, whose own ``div(nhat)`` is ``~1/r`` with
    ``r > R``, too low. Adami's own reproducing divergence (eq. 20) is
    ``method="reproducing"``; on these lattices it reads higher than the matrix form
    (docs/validation.md, "Smoothing the jump model's curvature"). Arguments as
    :func:`csf_accel`; ``return_parts`` returns ``(acc, gradC, kappa)``.
    Acceleration ``-sigma kappa_a grad C_a / rho_a``. (Adami's full scheme also changes the
    momentum equation's pressure and viscous terms; only the surface force is taken here.)
    """
    n_own = g.n_owned
    c = colour(phase)
    jump = (c[g.j] != c[g.i]) & _fluid_pairs(g)
    ra, rb = rho[g.i], rho[g.j]
    va, vb = vol[g.i], vol[g.j]
    sign = 2.0 * c[g.i] - 1.0           # liquid a: the other phase (gas) is at -n; gas a: at +n
    coef = jump * sign * (va * va + vb * vb) / va * ra / (ra + rb)
    gradC = -g.sum(coef[:, None] * g.gradw)   # sum C_b grad W points to b; minus for liquid a
    # sign bookkeeping: for gas a, sign = -1, so -(-1) = +: towards the liquid; for liquid a,
    # sign = +1, so -: away from the gas. Both point from gas to liquid.
    gradC /= np.reshape(np.asarray(moment, float), (-1, 1)) if np.ndim(moment) else float(moment)
    gradC[phase[:n_own] == WALL] = 0.0
    n = interface_normal(g, phase, vol, moment)
    kappa = _kappa(g, n, vol, h, eps, exchange, method, smooth, w0)
    acc = -sigma * kappa[:, None] * gradC / rho[:n_own, None]
    return (acc, gradC, kappa) if return_parts else acc


def capillary_dt(h: float, sigma: float, rho_l: float, rho_g: float) -> float:
    """Capillary time-step limit ``0.125 sqrt((rho_l + rho_g) h^3 / (2 pi sigma))``.

    The form is Brackbill, Kothe & Zemach's (1992): the fastest capillary wave resolved at
    wavelength ~h must not cross a particle spacing in one step. The coefficient is half the
    0.25 of Morris (2000) because the liquid's step is what it bounds: with an inviscid gas on
    the other side (the oscillating drop at 1000:1, ``dx = 0.1``) the curvature's noise, the
    gas next to the interface and the liquid's pressure drive one another up once the
    liquid's step passes about 0.65 of the 0.25 form's limit, whether the gas steps with the
    liquid or sub-steps within it (docs/validation.md, section 13.9). ``inf`` when
    ``sigma = 0``.
    """
    if sigma <= 0:
        return math.inf
    return 0.125 * math.sqrt((rho_l + rho_g) * h ** 3 / (2.0 * math.pi * sigma))


class _Tension(Model):
    """What the three surface-tension models share: ``sigma``, the capillary limit
    (:func:`capillary_dt`), and the curvature pass (the ``csf`` normal and curvature; the
    ``adami`` model its own weighted normal)."""

    def __init__(self, cfg_st, rho_l: float, rho_g: float) -> None:
        self.sigma, self.smooth = cfg_st.sigma, cfg_st.smoothing
        self.rho_l, self.rho_g = rho_l, rho_g
        self.body = adami_accel if cfg_st.model == "adami" else csf_accel

    def dt_limits(self, sim, umax: float) -> dict:
        return {"capillary": capillary_dt(sim.h, self.sigma, self.rho_l, self.rho_g)}

    def _pass(self, sim, st):
        import time
        t0 = time.perf_counter()
        out = self.body(st.g, sim.parts.phase, st.vol, sim.parts.rho, self.sigma, sim.h,
                        sim.lc_liq["moment"], exchange=sim.exchange, w0=sim.w0,
                        smooth=self.smooth, return_parts=True)
        sim.timers["surface_tension"] += time.perf_counter() - t0
        return out


class BodyForceTension(_Tension):
    """``csf`` (Brackbill et al. 1992, Morris 2000, the paper's sec. 3.3: :func:`csf_accel`) or
    ``adami`` (Adami, Hu & Adams 2010: :func:`adami_accel`): surface tension as a body force
    ``-sigma kappa n / rho`` on both phases."""

    name = "surface tension (body force)"

    def accel(self, sim, st) -> np.ndarray:
        return self._pass(sim, st)[0]


class JumpTension(_Tension):
    """``jump``: the Young–Laplace jump ``p_gas - p_liquid = sigma kappa`` put into the values
    each phase sees of the other (``st.jump``), no body force. With the ghost boundary the
    curvature is carried to the interface point the ghost values refer to
    (:func:`~.boundary.curvature_at_interface`) and taken from the gas row there
    (:func:`~.boundary.interface_average`).

    Why: a body force spreads the jump over a kernel width, and the projection then holds
    only part of it (docs/validation.md, "Young–Laplace"); the jump in the Dirichlet values
    puts all of it where the interface is."""

    name = "surface tension (jump)"

    def __init__(self, cfg_st, rho_l: float, rho_g: float, at_interface: bool) -> None:
        super().__init__(cfg_st, rho_l, rho_g)
        self.body = csf_accel           # its curvature; the body force itself is not used
        self.at_interface = at_interface

    def boundary(self, sim, st) -> None:
        from .. import GAS
        from .boundary import curvature_at_interface, interface_average, interface_distance
        _, _, kappa = self._pass(sim, st)
        if self.at_interface:
            n = sim.parts.n_owned
            gas = sim.parts.phase[:n] == GAS
            d = interface_distance(st.g, st.vol, sim.w0, sim.tables, sim.dx)
            kappa = curvature_at_interface(kappa, d, gas, sim.dim)
            near = (d < sim.dx) & gas                  # the gas row at the interface
            both = sim.exchange(np.stack([kappa * near, near.astype(float)]
                                         + [np.zeros(n)] * (sim.dim - 2), axis=1))
            kappa = interface_average(st.g, both[:, 0], both[:, 1], sim.w0)
        st.jump = sim.exchange(self.sigma * kappa)


__all__ = ["colour", "interface_normal", "curvature", "smooth_curvature", "csf_accel",
           "adami_accel", "capillary_dt", "EPS_FILTER", "BodyForceTension", "JumpTension"]
