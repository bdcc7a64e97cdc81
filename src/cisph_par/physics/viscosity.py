"""Viscosity: the second term of eq. 1, within the liquid and within the gas."""
from __future__ import annotations

import numpy as np

from . import PairGeom
from .model import Model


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
    coef = 2.0 * nu_pair * vol[g.j] * g.F
    return g.sum(coef[:, None] * (v[g.i] - v[g.j])) / np.reshape(moment, (-1, 1))


def pair_viscosity(phi: np.ndarray, phj: np.ndarray, nu: dict) -> np.ndarray:
    """Per-pair ``nu``: ``nu[code_a]`` where ``b`` is one of ``code_a``'s partners, else 0.

    ``nu`` maps a phase code to ``(nu, partner codes)``.
    """
    out = np.zeros(len(phi))
    for code, (value, partners) in nu.items():
        if value > 0:
            out[(phi == code) & np.isin(phj, partners)] = value
    return out


class Viscosity(Model):
    """The viscous term of eq. 1 (:func:`viscous_accel`) between the pairs of phases the
    interaction table gives it (:data:`~cisph_par.physics.phases.INTERACTIONS`), each pair with
    the ``nu`` of the row's phase; and the viscous limit ``0.125 h^2 / nu_max``.

    ``partners`` maps a phase code to ``(nu, partner codes)``."""

    name = "viscosity"

    def __init__(self, partners: dict) -> None:
        self.partners = partners
        self.nu_max = max([nu for nu, _ in partners.values()] + [0.0])

    def dt_limits(self, sim, umax: float) -> dict:
        return {"viscous": 0.125 * sim.h * sim.h / self.nu_max} if self.nu_max > 0 else {}

    def rebuild(self, sim) -> None:
        self.nu_pair = pair_viscosity(sim.phi, sim.phj, self.partners)
        slip = sim.parts.f.get("slip")
        if slip is not None:      # a free-slip wall exerts no shear on either phase
            self.nu_pair = self.nu_pair * (1.0 - slip[sim.pj])

    def accel(self, sim, st) -> np.ndarray:
        return viscous_accel(st.g, sim.parts.v, st.vol, self.nu_pair, sim.moment)
