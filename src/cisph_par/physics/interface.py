"""The liquid's boundaries as models: which gas pressures the liquid sees (the interface row),
and the ghost or penalty form of its Dirichlet values. The formulas are in
:mod:`~cisph_par.physics.boundary`; the choice between them is the scene's
``[solver] boundary`` and ``interface_row`` (docs/method.md, "Boundary values").
"""
from __future__ import annotations

from .. import GAS
from .boundary import (bulk_gas_pressure, interface_gas_pressure, liquid_boundary)
from .model import Model


class SeenRow(Model):
    """``interface_row = "seen"``: the liquid sees the gas row at the interface at the Shepard
    average of the gas behind it (:func:`~.boundary.interface_gas_pressure`); the gas itself
    keeps that row's own pressure."""

    name = "interface row (seen)"
    fields = (("p_seen", float, False),)
    sends = {"boundary": ("p_seen",)}

    def _seen(self, sim, st):
        return interface_gas_pressure(st.g, st.vol, sim.parts.p, sim.dx, rho=sim.parts.rho,
                                      body=sim.body_force)

    def boundary(self, sim, st) -> None:
        parts, n = sim.parts, sim.parts.n_owned
        parts.f["p_seen"][:n] = self._seen(sim, st)[:n]
        st.p_seen = parts.f["p_seen"]


class PressureRow(SeenRow):
    """``interface_row = "pressure"``: that row takes that pressure in every use (the gas's own
    momentum, the wall, ``P_B``), and the liquid sees it as it is.

    Why: with the liquid alone seeing the replacement, the liquid pushes the row into the gas
    and the rows behind it follow a compression stiffer than geometric (docs/validation.md,
    "The interface row and the bulk band")."""

    name = "interface row (pressure)"
    substep = True
    sends = {"state": ("p",), "boundary": ("p_seen",)}

    def state(self, sim, st) -> None:
        parts, n = sim.parts, sim.parts.n_owned
        gas = parts.phase[:n] == GAS
        p = interface_gas_pressure(st.g, parts.m / parts.rho, parts.p, sim.dx, rho=parts.rho,
                                   body=sim.body_force)
        parts.p[:n][gas] = p[gas]

    def _seen(self, sim, st):
        return sim.parts.p


class BulkBand(PressureRow):
    """``interface_row = "bulk"`` (the default): as ``"pressure"``, and the liquid sees the gas
    band next to it at the pressure of the gas behind it (:func:`~.boundary.bulk_gas_pressure`).

    Why: under the symmetric eq. 1 the gas rows next to the liquid's lattice settle off the
    bulk by a fixed fraction of the compression, and the liquid, which reads them as Dirichlet
    values, would feel a gas too stiff at every resolution (docs/method.md, "The interface row
    and the bulk band")."""

    name = "interface row (bulk)"

    def _seen(self, sim, st):
        return bulk_gas_pressure(st.g, st.vol, sim.parts.p, sim.exchange, rho=sim.parts.rho,
                                 body=sim.body_force)


INTERFACE_ROWS = {"seen": SeenRow, "pressure": PressureRow, "bulk": BulkBand}


class GhostBoundary(Model):
    """``boundary = "ghost"`` (the default): the liquid's Dirichlet values at the gas and at the
    free surface as ghost values extrapolated through the boundary
    (:func:`~.boundary.liquid_boundary`), in the PPE and in eq. 6 alike."""

    name = "ghost boundary"

    def boundary(self, sim, st) -> None:
        vol = st.vol if st.vol_liq is None else st.vol_liq
        st.ghost = liquid_boundary(st.g, vol, sim.w0, sim.lc_liq["sigma0"],
                                   sim.lc_liq["g_full"], sim.tables, sim.dx)


class PenaltyBoundary(Model):
    """``boundary = "penalty"`` (the paper's form, ``method = "paper"``): the gas values at the
    gas particles, and eq. 4's missing-support penalty at ``P_inf``, geometric
    (``g_full - sum V |F|``) so that it vanishes wherever the support is full. It adds nothing
    to a step: the projection uses the penalty whenever no ghost weights are given."""

    name = "penalty boundary"


BOUNDARIES = {"ghost": GhostBoundary, "penalty": PenaltyBoundary}
