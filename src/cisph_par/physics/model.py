"""The protocol every physics model of the step follows, and the state one step passes along.

A model is one term or one boundary treatment: the gas law, viscosity, gravity, surface
tension, the interface row, the ghost boundary, the relaxation, shifting, the wall pressure.
It says what it needs (``fields``: the particle fields it adds; ``sends``: which fields travel
to the ghosts after which hook) and what it gives, through the hooks of the fixed pipeline
(:meth:`cisph_par.integrator.Simulation.step`), in this order::

    state     equations of state and derived values (gas density and pressure, wall pressure)
    accel     an explicit acceleration of every owned particle (viscosity, gravity, CSF)
    boundary  the values one phase sees of another (the gas pressure the liquid sees, the
              Young-Laplace jump, the ghost weights)
    target    a divergence the projection should give the liquid instead of 0 (relaxation)
    wall      the PPE rows of the walls the liquid touches, once u* is known (liquid wall)
    after     a change after the update (shifting)

plus ``dt_limits`` (its time-step limits, by name), ``rebuild`` (per-pair data that only change
when the neighbour list is rebuilt) and ``start`` (once, on a fresh run, after the initial
pressure). A hook a model does not override is never called, so a term a scene does not use
costs nothing. Adding a term is one new class and one entry in
:data:`cisph_par.physics.phases.INTERACTIONS` or :data:`cisph_par.physics.phases.SCENE_MODELS`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from . import PairGeom

if TYPE_CHECKING:
    from ..integrator import Simulation

HOOKS = ("state", "accel", "boundary", "target", "wall", "after", "rebuild", "start")


@dataclass
class StepState:
    """What one step's stages hand on to the next (built once per step, then discarded).

    ``p_seen`` holds, for owned + ghost rows, the gas pressures the liquid sees (the particles'
    own ``p`` unless an interface treatment replaces them); ``jump`` the Young–Laplace jump
    ``sigma kappa`` the phases see across the interface; ``ghost`` the liquid's ghost-boundary
    weights (:class:`~cisph_par.physics.boundary.LiquidBoundary`), None for the penalty form."""

    g: PairGeom
    dt: float
    t: float
    vol: Optional[np.ndarray] = None
    p_seen: Optional[np.ndarray] = None
    jump: Optional[np.ndarray] = None
    ghost: Any = None
    wall_rows: Any = None     # the walls' PPE rows for the liquid (CSR), or None
    vol_liq: Optional[np.ndarray] = None   # volumes as the liquid counts them (walls ramped)


class Model:
    """Base of every model: all hooks are no-ops, and none is called unless overridden."""

    name = "model"
    #: (field name, dtype, is a vector) that the model adds to the particles
    fields: tuple = ()
    #: hook -> the fields the model writes there and the ghosts need: the pipeline sends
    #: them through the halo right after that hook
    sends: dict = {}
    #: the model's ``state`` and ``accel`` run again in every gas sub-step (they act on the
    #: gas or on the walls it sees); a model without it is held over the liquid's step
    substep: bool = False

    def setup(self, sim: "Simulation") -> None:
        """Once, before the first neighbour build: constants and fields."""

    def dt_limits(self, sim: "Simulation", umax: float) -> dict:
        """Time-step limits by name (the smallest of all models' binds)."""
        return {}

    def rebuild(self, sim: "Simulation") -> None:
        """After a neighbour rebuild: per-pair data fixed until the next one."""

    def start(self, sim: "Simulation") -> None:
        """Once on a fresh run (not a restart), after the initial pressure."""

    def state(self, sim: "Simulation", st: StepState) -> None:
        """Equations of state and derived particle values, sent to the ghosts."""

    def accel(self, sim: "Simulation", st: StepState) -> Optional[np.ndarray]:
        """An explicit acceleration (n_owned, dim), or None."""
        return None

    def boundary(self, sim: "Simulation", st: StepState) -> None:
        """The values one phase sees of another (``st.p_seen``, ``st.jump``, ``st.ghost``)."""

    def target(self, sim: "Simulation", st: StepState) -> Optional[np.ndarray]:
        """A target divergence per owned liquid row for the projection, or None."""
        return None

    def wall(self, sim: "Simulation", st: StepState) -> None:
        """The walls' PPE rows (``st.wall_rows``), inside the projection once ``u*`` is known."""

    def after(self, sim: "Simulation", st: StepState) -> None:
        """After the positions are updated (the step number not yet advanced)."""


def overrides(model: Model, hook: str) -> bool:
    """Whether ``model`` implements ``hook`` (else the pipeline skips it)."""
    return getattr(type(model), hook) is not getattr(Model, hook)
