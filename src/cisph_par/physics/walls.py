"""Walls of fixed particles for the gas: pressure as a Shepard average of the gas next to them."""
from __future__ import annotations

import numpy as np

from .. import GAS
from . import PairGeom


def wall_pressure(g: PairGeom, p: np.ndarray, fallback: float) -> np.ndarray:
    """``p_w = sum_{b gas} p_b W_wb / sum_{b gas} W_wb`` for each owned particle (use wall rows).

    Wall rows with no gas within reach get ``fallback``; they take part in no gas sum.
    """
    gas_j = g.phj == GAS
    num = g.sum(np.where(gas_j, p[g.j] * g.w, 0.0))
    den = g.sum(np.where(gas_j, g.w, 0.0))
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), fallback)
