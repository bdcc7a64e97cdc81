"""Liquid viscosity: the second term of eq. 1 between liquid particles."""
from __future__ import annotations

import numpy as np

from .. import LIQUID
from . import PairGeom


def liquid_viscous_accel(g: PairGeom, v: np.ndarray, vol: np.ndarray, phase: np.ndarray,
                         nu: float, moment: float) -> np.ndarray:
    """``sum_b m_b (mu_a + mu_b)/(rho_a rho_b) F_ab u_ab`` over liquid b, i.e. ``nu`` times the
    ``F_ab`` Laplacian ``2 sum_b V_b u_ab F_ab`` (divided by the lattice moment ``m``).

    The gas is inviscid (as the paper), so only liquid neighbours enter; a small ``nu`` damps
    the liquid's odd-even mode (DESIGN.md).
    """
    liq_j = phase[g.j] == LIQUID
    coef = np.where(liq_j, 2.0 * nu * vol[g.j] * g.F, 0.0)
    return g.sum(coef[:, None] * (v[g.i] - v[g.j])) / moment
