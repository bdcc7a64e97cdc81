"""The ambient pressure ``P_inf(t)`` that acts at the liquid's free surface (paper eqs. 17, 22).

It is physics of the scene, not of its reference: the step reads it at the free surface and
the Rayleigh–Plesset references (:mod:`cisph_par.rp`) take the same object, so the forcing
the particles feel and the one the reference integrates cannot drift apart.

Two forms (``[ambient] form``):

* ``"sine"`` (the default): ``P_inf = p0 + amplitude sin(2 pi t / period)``, the paper's
  forcing for both bubbles (eq. 17 planar, eq. 22 circular);
* ``"step"``: ``P_inf = p0`` for ``t <= t_step`` and ``p1`` after, a sudden change of the
  ambient (a collapse when ``p1 > p0``). Why left-continuous, ``P_inf(t_step) = p0``: a step
  of the run from ``t`` to ``t + dt`` reads ``P_inf(t + dt)``, so with ``t_step = 0`` the
  very first step (from rest, the gas settled at ``p0``) already feels ``p1``, while the
  value at ``t = 0`` (the series' first row, the settling, the equilibrium the references
  linearise about) is the pre-step ``p0``.

A discontinuity would cost an integrator its order, so :meth:`AmbientPressure.segments`
cuts ``[0, t_end]`` at the step and gives each piece its own smooth forcing, which the
references integrate piece by piece (:func:`cisph_par.rp.solve`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

FORMS = ("sine", "step")


@dataclass(frozen=True)
class AmbientPressure:
    """``P_inf(t)``: ``p0 + amplitude sin(2 pi t / period)`` (constant if ``period`` is inf or
    ``amplitude`` 0), or with ``form="step"`` ``p0`` up to ``t_step`` and ``p1`` after."""

    p0: float
    amplitude: float = 0.0
    period: float = math.inf
    form: str = "sine"
    p1: Optional[float] = None
    t_step: float = 0.0

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"ambient form {self.form!r}: one of {', '.join(FORMS)}")
        if self.form == "step" and (self.p1 is None or self.amplitude != 0.0):
            raise ValueError("ambient step: needs p1 and no amplitude")
        if self.form == "sine" and self.p1 is not None:
            raise ValueError("ambient sine: p1 is the step form's")

    @property
    def is_step(self) -> bool:
        return self.form == "step"

    def _constant(self) -> bool:
        return self.amplitude == 0.0 or not math.isfinite(self.period)

    def __call__(self, t: Any) -> Any:
        """Vectorized: ``t`` may be a float or an array."""
        t = np.asarray(t, dtype=float)
        if self.is_step:
            return np.where(t > self.t_step, float(self.p1), self.p0)
        if self._constant():
            return self.p0 + 0.0 * t
        return self.p0 + self.amplitude * np.sin(2.0 * np.pi * t / self.period)

    def scalar(self, t: float) -> float:
        """Scalar form for the RK4 loop and the step (math.sin is much cheaper than numpy on a
        scalar: docs/validation.md, "The whole step")."""
        if self.is_step:
            return self.p1 if t > self.t_step else self.p0
        if self._constant():
            return self.p0
        return self.p0 + self.amplitude * math.sin(2.0 * math.pi * t / self.period)

    @property
    def frequency(self) -> Optional[float]:
        """Forcing frequency ``1/period``, or None when the pressure is constant or a step."""
        if self.is_step or self._constant() or self.period <= 0.0:
            return None
        return 1.0 / self.period

    @property
    def levels(self) -> tuple[float, ...]:
        """The constant levels a step holds, ``(p0, p1)``; ``()`` for the sine."""
        return (self.p0, float(self.p1)) if self.is_step else ()

    def constant_at(self, t: float) -> "AmbientPressure":
        """The ambient held at its value ``P_inf(t)``: what the gas settles against before
        ``t = 0`` (``Simulation.settle``), the pre-step ``p0`` for a step at ``t_step >= 0``."""
        return AmbientPressure(self.scalar(t))

    def segments(self, t_end: float) -> list[tuple[float, float, Callable[[float], float]]]:
        """``[(a, b, p), ...]`` covering ``[0, t_end]``, ``p`` smooth on the closed ``[a, b]``
        and equal to ``P_inf`` inside it: one piece for the sine, the step cut at ``t_step``
        when ``0 < t_step < t_end`` (each side a constant, so ``p(a)`` is the right limit)."""
        if not self.is_step:
            return [(0.0, t_end, self.scalar)]
        p0, p1 = self.p0, float(self.p1)
        if self.t_step >= t_end:
            return [(0.0, t_end, lambda t: p0)]
        if self.t_step <= 0.0:
            return [(0.0, t_end, lambda t: p1)]
        return [(0.0, self.t_step, lambda t: p0), (self.t_step, t_end, lambda t: p1)]


def ambient_from_config(amb: Any) -> AmbientPressure:
    """The scene's ``[ambient]`` section as an :class:`AmbientPressure`."""
    if getattr(amb, "form", "sine") == "step":
        return AmbientPressure(float(amb.p0), form="step", p1=float(amb.p1),
                               t_step=float(amb.t_step))
    period = amb.period if amb.period else math.inf
    return AmbientPressure(float(amb.p0), float(amb.amplitude or 0.0), float(period))
