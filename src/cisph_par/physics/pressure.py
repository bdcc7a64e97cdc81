"""Pressure accelerations: eq. 1 (symmetric, the gas) and eq. 6 (the liquid, free surface)."""
from __future__ import annotations

import numpy as np

from . import PairGeom


def gas_pressure_accel(g: PairGeom, p: np.ndarray, rho: np.ndarray, vol: np.ndarray,
                       moment: float) -> np.ndarray:
    """First term of eq. 1: ``-sum_b m_b (p_a + p_b)/(rho_a rho_b) grad_a W_ab / m``.

    Written with volumes, ``-(1/rho_a) sum_b V_b (p_a + p_b) grad_a W_ab``: pairwise
    antisymmetric, so momentum is conserved between gas, walls and liquid. Divided by the
    lattice moment ``m`` so that a uniform pressure gradient gives the exact force (DESIGN.md:
    the force per over-pressure otherwise tends to ``m`` at first order).
    """
    n = g.n_owned
    coef = vol[g.j] * (p[g.i] + p[g.j])
    return -g.sum(coef[:, None] * g.gradw) / (rho[:n, None] * moment)


def liquid_pressure_accel(g: PairGeom, p: np.ndarray, rho: np.ndarray, vol: np.ndarray,
                          p_inf: float, moment: float) -> np.ndarray:
    """Eq. 6 for every liquid particle: ``-(1/rho_a) sum_b V_b (p_b - P_inf) grad_a W_ab / m``.

    Eq. 6 adds to the symmetric sum the missing neighbours at pressure ``P_inf``; since a full
    lattice has ``sum_b V_b grad_a W_ab = 0``, the ``p_a`` terms cancel and what is left is
    this difference form, which needs no free-surface detection and is exact (times ``m``) for
    a linear pressure.
    """
    n = g.n_owned
    coef = vol[g.j] * (p[g.j] - p_inf)
    return -g.sum(coef[:, None] * g.gradw) / (rho[:n, None] * moment)
