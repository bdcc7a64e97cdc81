"""Viscosity: the second term of eq. 1, within the liquid and within the gas."""
from __future__ import annotations

import numpy as np

from . import PairGeom
from .model import Model
from .numerics import correction_matrix, inv_small, scatter_outer, scatter_sum


def viscous_accel(g: PairGeom, v: np.ndarray, vol: np.ndarray, nu_pair: np.ndarray,
                  moment: np.ndarray) -> np.ndarray:
    """Eq. 1's second term, ``sum_b m_b (mu_a + mu_b)/(rho_a rho_b) F_ab u_ab`` (``F_ab`` of
    eq. 2), with a per-pair ``nu``, i.e. ``nu`` times the ``F_ab`` Laplacian
    ``2 sum_b V_b u_ab F_ab`` (divided by the lattice moment ``m``).

    ``nu_pair`` (see :func:`pair_viscosity`) is the liquid's ``nu`` between liquid particles
    and between liquid and a no-slip wall, the gas's between gas and gas or a no-slip wall
    (the wall particles carry the wall's velocity), and 0 across the interface and against a
    free-slip wall. The
    liquid's small ``nu`` damps its odd-even mode (docs/method.md); the gas's damps lattice noise.
    Both vanish on a linear velocity field over a full support, so neither touches the rigid
    slab nor the bulk of a uniform compression, and the Rayleigh–Plesset dynamics are those of
    the inviscid paper. The rows next to another phase sum over their own phase only, and there
    a linear field leaves a force: on the circular bubble's compression it pushes the outer gas
    rows outward, where the bulk feels next to nothing (docs/validation.md, "The gas's
    viscosity").
    """
    from ..pairloops import viscous_sum
    return viscous_sum(g.i, g.j, nu_pair, vol, g.F, np.ascontiguousarray(v, float),
                       g.n_owned) / np.reshape(moment, (-1, 1))


def corrected_gradient(g: PairGeom, v: np.ndarray, vol: np.ndarray, sel: np.ndarray,
                       rows: np.ndarray, min_det: float | None = None) -> np.ndarray:
    """The corrected velocity gradient ``L_a = D_a M_a^{-1}`` (n, d, d) on the owned ``rows``
    (a mask), ``D_a = sum_b V_b (u_b - u_a) (x) grad_a W_ab`` and ``M_a`` the Bonet–Lok matrix,
    both over the pairs ``sel``: exact for a linear velocity field on any support. Zero
    elsewhere, and (``min_det``) where ``det M_a`` is not above it."""
    n, dim = g.n_owned, g.rij.shape[1]
    i, j = g.i[sel], g.j[sel]
    vg = vol[j][:, None] * g.gradw[sel]
    D = scatter_outer(i, v[j] - v[i], vg, n)
    M = correction_matrix(i, g.rij[sel], vg, n)
    ok = rows.copy()
    if min_det is not None:
        ok[ok] = np.linalg.det(M[ok]) > min_det
    L = np.zeros((n, dim, dim))
    L[ok] = np.einsum("akl,alm->akm", D[ok], inv_small(M[ok]))
    return L


def linear_part(g: PairGeom, v: np.ndarray, vol: np.ndarray, nu_pair: np.ndarray,
                moment: np.ndarray, rows: np.ndarray, exchange) -> np.ndarray:
    """The share of :func:`viscous_accel` that a linear velocity field makes in the rows
    ``rows`` (a mask over owned and ghost particles), ``sum_b 2 nu_ab V_b F_ab Lbar_ab r_ab / m``
    with ``Lbar_ab = (L_a + L_b) / 2`` (``L_a`` alone where ``b`` is not such a row) and ``L_a``
    the corrected velocity gradient over the row's viscous partners
    (``D_a M_a^{-1}``, ``D_a = sum_b V_b (u_b - u_a) (x) grad_a W_ab``, ``M_a`` the Bonet–Lok
    matrix over the same pairs), exact for a linear field on any support.

    Why: on a full support the ``F_ab`` Laplacian of a linear field is zero, but a row whose
    support is cut (a gas row next to the liquid: it sums the gas only) reads the field's
    gradient as a force, a spurious normal stress ``~ mu u / h`` wherever the gas is
    compressed or expanded (docs/validation.md, section 9.4). Taking this share away leaves
    the Laplacian of what is not linear, the lattice noise the gas's viscosity is there to
    damp; the pair average keeps the pair forces equal and opposite."""
    n, dim = g.n_owned, g.rij.shape[1]
    sel = (nu_pair > 0.0) & rows[g.i]
    i, j = g.i[sel], g.j[sel]
    # a full support has M = identity (det 1); a row with too few partners keeps L = 0
    L = corrected_gradient(g, v, vol, sel, rows[:n], min_det=1e-3)
    full = np.stack([exchange(L[:, k, :]) for k in range(dim)], 1)    # owned + ghost rows
    Lbar = 0.5 * (full[i] + np.where(rows[j][:, None, None], full[j], full[i]))
    c = 2.0 * nu_pair[sel] * vol[j] * g.F[sel]
    lin = c[:, None] * np.einsum("pkl,pl->pk", Lbar, g.rij[sel])
    return scatter_sum(i, lin, n) / np.reshape(moment, (-1, 1))


def pair_viscosity(phi: np.ndarray, phj: np.ndarray, nu: dict, cross: dict | None = None
                   ) -> np.ndarray:
    """Per-pair ``nu``: ``nu[code_a]`` where ``b`` is one of ``code_a``'s partners, else 0;
    then ``cross[(code_a, code_b)]`` for the pairs of two phases it names.

    ``nu`` maps a phase code to ``(nu, partner codes)``.
    """
    out = np.zeros(len(phi))
    for code, (value, partners) in nu.items():
        if value > 0:
            out[(phi == code) & np.isin(phj, partners)] = value
    for (a, b), value in (cross or {}).items():
        out[(phi == a) & (phj == b)] = value
    return out


def interface_nu(mu_a: float, mu_b: float, rho_a: float) -> float:
    """The ``nu`` a row of phase ``a`` uses with a neighbour of phase ``b`` across the
    interface: ``mu_ab / rho_a``, ``mu_ab = 2 mu_a mu_b / (mu_a + mu_b)`` (Hu & Adams 2006,
    eq. 12; the harmonic mean keeps the shear stress continuous across a jump of viscosity).
    Dividing the same ``mu_ab`` by each row's own density makes the pair's forces
    ``m_a a_a = -m_b a_b``: momentum is conserved across the interface."""
    return 2.0 * mu_a * mu_b / (mu_a + mu_b) / rho_a if mu_a > 0 and mu_b > 0 else 0.0


class Viscosity(Model):
    """The viscous term of eq. 1 (:func:`viscous_accel`) between the pairs of phases the
    interaction table gives it (:data:`~cisph_par.physics.phases.INTERACTIONS`), each pair with
    the ``nu`` of the row's phase; and the viscous limit ``0.125 h^2 / nu_max``.

    ``partners`` maps a phase code to ``(nu, partner codes)``; ``cross`` (optional) a pair of
    phase codes to the ``nu`` between them (:func:`interface_nu`, ``[physics]
    interface_viscosity``)."""

    name = "viscosity"
    substep = True

    def __init__(self, partners: dict, cross: dict | None = None,
                 linear_free: tuple = ()) -> None:
        from .. import GAS
        self.partners, self.cross = partners, cross or {}
        self.linear_free = tuple(linear_free)   # row phase codes whose linear part is removed
        # each row phase's largest nu, the gas's apart: its limit binds the gas's step alone
        rows = {code: nu for code, (nu, _) in partners.items()}
        for (a, _), nu in self.cross.items():
            rows[a] = max(rows.get(a, 0.0), nu)
        self.nu_gas = rows.pop(GAS, 0.0)
        self.nu_max = max(rows.values(), default=0.0)

    def dt_limits(self, sim, umax: float) -> dict:
        """``0.125 h^2 / nu``: "viscous" for the liquid's rows (and the walls'), "gas
        viscous" for the gas's, which multi-rate stepping applies to the gas's sub-steps."""
        out = {}
        if self.nu_max > 0:
            out["viscous"] = 0.125 * sim.h * sim.h / self.nu_max
        if self.nu_gas > 0:
            out["gas viscous"] = 0.125 * sim.h * sim.h / self.nu_gas
        return out

    def rebuild(self, sim) -> None:
        self.nu_pair = pair_viscosity(sim.phi, sim.phj, self.partners, self.cross)
        slip = sim.parts.f.get("slip")
        if slip is not None:      # a free-slip wall exerts no shear on either phase
            self.nu_pair = self.nu_pair * (1.0 - slip[sim.pj])

    def accel(self, sim, st) -> np.ndarray:
        nu = self.nu_pair if st.g.sub is None else self.nu_pair[st.g.sub]
        acc = viscous_accel(st.g, sim.parts.v, st.vol, nu, sim.moment)
        if self.linear_free:
            rows = np.isin(sim.parts.phase, self.linear_free)
            acc -= linear_part(st.g, sim.parts.v, st.vol, nu, sim.moment, rows, sim.exchange)
        return acc


def liquid_stress(g: PairGeom, v: np.ndarray, vol: np.ndarray, rows: np.ndarray,
                  mu: float, no_slip: np.ndarray) -> np.ndarray:
    """The viscous stress ``sigma_a = mu (L_a + L_a^T)`` on the owned ``rows`` (n, d, d), from
    the corrected velocity gradient ``L_a = D_a M_a^{-1}``,
    ``D_a = sum_b V_b (u_b - u_a) (x) grad_a W_ab`` over the liquid neighbours and the no-slip
    wall neighbours (at the wall's velocity; ``no_slip`` per pair), ``M_a`` the Bonet–Lok
    matrix over the same neighbours: exact for a linear velocity field on any support."""
    from .. import LIQUID, WALL
    sel = rows[g.i] & ((g.phj == LIQUID) | ((g.phj == WALL) & no_slip))
    L = corrected_gradient(g, v, vol, sel, rows)
    return mu * (L + np.transpose(L, (0, 2, 1)))


class StressViscosity(Model):
    """The liquid's viscous force as the divergence of its stress (``[phase.liquid]
    viscous_form = "stress"``), in the symmetric form of eq. 1's pressure term::

        a_a = (1 / rho_L) sum_b V_b (sigma_a + sigma_b) . grad_a W_ab / m,

    ``sigma`` from :func:`liquid_stress`, ``b`` over the liquid neighbours and the walls (a
    wall neighbour carries the row's own stress: the stress continued into the wall). A gas
    neighbour or the ambient beyond a free surface is missing, which this form counts as
    ``-sigma_a``: the stress vanishes midway, the traction-free interface. Why: in the bulk it
    is ``mu lap u`` like the ``F_ab`` Laplacian, but the Laplacian of a potential flow is zero,
    so the Laplacian form damps an oscillating drop or a rising bubble only through the rows
    its truncated support disturbs (about half the theory's dissipation; docs/validation.md,
    section 21), while this form dissipates ``sum_a V_a 2 mu e_a : e_a``, the
    potential flow's ``int 2 mu e : e`` (Lamb 1932, sec. 348)."""

    name = "stress viscosity"

    def __init__(self, nu: float, rho: float, nu_total: float | None = None) -> None:
        # nu: this form's share; nu_total: the liquid's whole nu (with the Laplacian's share),
        # which the viscous time-step limit is of
        self.mu, self.rho = nu * rho, rho
        self.nu_total = nu if nu_total is None else nu_total

    def dt_limits(self, sim, umax: float) -> dict:
        return {"viscous": 0.125 * sim.h * sim.h / self.nu_total}

    def rebuild(self, sim) -> None:
        from .. import WALL
        slip = sim.parts.f.get("slip")
        wall = sim.phj == WALL
        self.no_slip = wall & (slip[sim.pj] < 0.5) if slip is not None else wall

    def accel(self, sim, st) -> np.ndarray:
        from .. import LIQUID, WALL
        g, parts, n, dim = st.g, sim.parts, sim.parts.n_owned, sim.dim
        liq = parts.phase[:n] == LIQUID
        sig = liquid_stress(g, parts.v, st.vol, liq, self.mu, self.no_slip)
        rows = [sim.exchange(sig[:, k, :]) for k in range(dim)]     # owned + ghost rows
        full = np.stack(rows, 1)
        sel = liq[g.i] & ((g.phj == LIQUID) | (g.phj == WALL))
        i, j = g.i[sel], g.j[sel]
        sj = np.where((g.phj[sel] == WALL)[:, None, None], full[i], full[j])
        vg = st.vol[j][:, None] * g.gradw[sel]
        f = np.einsum("pkl,pl->pk", full[i] + sj, vg)
        return scatter_sum(i, f, n) / (self.rho * np.reshape(sim.moment, (-1, 1)))
