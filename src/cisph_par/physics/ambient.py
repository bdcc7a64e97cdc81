"""The ambient pressure ``P_inf(t)`` that acts at the liquid's free surface (paper eqs. 17, 22).

It is physics of the scene, not of its reference: the step reads it at the free surface and
the Rayleigh–Plesset references (:mod:`cisph_par.rp`) take the same object, so the forcing
the particles feel and the one the reference integrates cannot drift apart.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np


@dataclass(frozen=True)
class AmbientPressure:
    """``P_inf(t) = p0 + amplitude sin(2 pi t / period)``; constant if ``period`` is inf.

    Why a sine: it is the paper's forcing for both bubbles (eq. 17 planar, eq. 22 circular)."""

    p0: float
    amplitude: float = 0.0
    period: float = math.inf

    def __call__(self, t: Any) -> Any:
        """Vectorized: ``t`` may be a float or an array."""
        if self.amplitude == 0.0 or not math.isfinite(self.period):
            return self.p0 + 0.0 * np.asarray(t, dtype=float)
        return self.p0 + self.amplitude * np.sin(2.0 * np.pi * np.asarray(t, dtype=float)
                                                 / self.period)

    def scalar(self, t: float) -> float:
        """Scalar form for the RK4 loop and the step (math.sin is much cheaper than numpy on a
        scalar: docs/validation.md, "The whole step")."""
        if self.amplitude == 0.0 or not math.isfinite(self.period):
            return self.p0
        return self.p0 + self.amplitude * math.sin(2.0 * math.pi * t / self.period)

    @property
    def frequency(self) -> Optional[float]:
        """Forcing frequency ``1/period``, or None when the pressure is constant."""
        if self.amplitude == 0.0 or not math.isfinite(self.period) or self.period <= 0.0:
            return None
        return 1.0 / self.period


def ambient_from_config(amb: Any) -> AmbientPressure:
    """The scene's ``[ambient]`` section as an :class:`AmbientPressure`."""
    period = amb.period if amb.period else math.inf
    return AmbientPressure(float(amb.p0), float(amb.amplitude or 0.0), float(period))
