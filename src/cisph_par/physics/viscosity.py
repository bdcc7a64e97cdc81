"""Viscosity: the second term of eq. 1, within the liquid and within the gas."""
from __future__ import annotations

import numpy as np

from . import PairGeom


def viscous_accel(g: PairGeom, v: np.ndarray, vol: np.ndarray, phase: np.ndarray,
                  nu: float, moment: float, partners: tuple) -> np.ndarray:
    """``sum_b m_b (mu_a + mu_b)/(rho_a rho_b) F_ab u_ab`` over neighbours b whose phase is in
    ``partners``, i.e. ``nu`` times the ``F_ab`` Laplacian ``2 sum_b V_b u_ab F_ab`` (divided
    by the lattice moment ``m``).

    The liquid takes liquid neighbours only; a small ``nu`` damps its odd-even mode (DESIGN.md).
    The gas, if given a ``nu``, takes gas and wall neighbours (walls at rest): the Laplacian of
    the bubble's uniform compression (a linear velocity field) is zero, so this damps particle
    noise without touching the Rayleigh–Plesset dynamics, which the paper's inviscid gas keeps
    by having no dissipation at all.
    """
    sel = np.isin(phase[g.j], partners)
    coef = np.where(sel, 2.0 * nu * vol[g.j] * g.F, 0.0)
    return g.sum(coef[:, None] * (v[g.i] - v[g.j])) / moment
