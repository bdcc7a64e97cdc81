"""Gravity: a uniform body force on every phase (``[physics] gravity``)."""
from __future__ import annotations

import math

import numpy as np

from .model import Model


class Gravity(Model):
    """``a = g`` on every owned particle (walls do not move, so theirs is never used), and the
    body-force limit ``cfl sqrt(h / |g|)`` (a particle starting from rest falls less than
    ``cfl^2 h / 2`` in one step)."""

    name = "gravity"
    substep = True

    def __init__(self, g) -> None:
        self.g = np.asarray(g, dtype=float)

    def dt_limits(self, sim, umax: float) -> dict:
        norm = float(np.linalg.norm(self.g))
        return {"body force": sim.cfg.time.cfl * math.sqrt(sim.h / norm)} if norm > 0 else {}

    def accel(self, sim, st) -> np.ndarray:
        return np.broadcast_to(self.g, (sim.parts.n_owned, sim.dim))
