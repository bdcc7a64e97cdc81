"""Walls of fixed particles for the gas: pressure as a Shepard average of the gas next to them."""
from __future__ import annotations

import numpy as np

from .. import GAS, WALL
from . import PairGeom
from .model import Model


def wall_pressure(g: PairGeom, p: np.ndarray, fallback: float) -> np.ndarray:
    """``p_w = sum_{b gas} p_b W_wb / sum_{b gas} W_wb`` for each owned particle (use wall rows).

    Wall rows with no gas within reach get ``fallback``; they take part in no gas sum.
    """
    gas_j = g.pairs(None, GAS)
    num = g.sum(np.where(gas_j, p[g.j] * g.w, 0.0))
    den = g.sum(np.where(gas_j, g.w, 0.0))
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), fallback)


class WallPressure(Model):
    """The wall's pressure, from the gas it bounds (:func:`wall_pressure`), each step after the
    gas law and the interface row; walls with no gas in reach take ``P_inf(t)``.

    Why a Shepard average: the symmetric eq. 1 then sees no pressure jump at the wall, so a gas
    at rest stays at rest against it (the walls are layers of fixed particles)."""

    name = "wall pressure"
    sends = {"state": ("p",)}

    def state(self, sim, st) -> None:
        parts, n = sim.parts, sim.parts.n_owned
        wall = parts.phase[:n] == WALL
        pw = wall_pressure(st.g, parts.p, sim.p_inf.scalar(st.t))
        parts.p[:n][wall] = pw[wall]
