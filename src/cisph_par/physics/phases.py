"""Phases, the treatment of each pair of phases, and the scene's models built from them.

Four kinds of neighbour a particle can have: ``liquid`` (incompressible, its pressure the
PPE's unknown), ``gas`` (compressible, explicit), ``wall`` (fixed particles) and ``ambient``
(the missing support beyond a free surface, at ``P_inf(t)``). :data:`INTERACTIONS` says, for
each ordered pair ``(a, b)``, how ``b`` acts on ``a`` beyond the symmetric pressure term of
eq. 1 (which every gas row sums over all its neighbours) and eq. 6 (which every liquid row
sums over all its neighbours). Its entries name treatments; :func:`build_models` turns the
treatments of the pairs a scene has into the model objects of its step, in the pipeline's
fixed order (:data:`ORDER`). Adding a boundary type or a term is one class and one entry here.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .. import GAS, LIQUID, PHASE_CODES, WALL
from ..errors import InputError

# (a, b): the treatments of b's influence on a ("viscosity": the viscous term between them,
# with a's nu; "gas law": a's density sums over b; "wall pressure": a takes b's pressure;
# "interface": b's pressure is a Dirichlet value for a's PPE, through the interface row and
# the boundary form; "free surface": the boundary form at P_inf; "liquid wall": the wall is an
# unknown of a's PPE with the wall condition as its row; "interface viscosity": the viscous
# term across the interface, with the pair's harmonic-mean mu, when [physics]
# interface_viscosity is on, built with "viscosity"). A pair absent from the table has no
# treatment and is refused where it occurs.
INTERACTIONS: dict = {
    ("gas", "gas"): ("gas law", "viscosity"),
    ("gas", "wall"): ("viscosity",),
    ("gas", "liquid"): ("interface viscosity",),
    ("wall", "gas"): ("wall pressure",),
    ("wall", "wall"): (),
    ("wall", "liquid"): ("liquid wall",),
    ("liquid", "liquid"): ("viscosity",),
    ("liquid", "wall"): ("liquid wall", "viscosity"),
    ("liquid", "gas"): ("interface row", "liquid boundary", "interface viscosity"),
    ("liquid", "ambient"): ("liquid boundary",),
}
# Models a scene switches on by a section of its own, not by a pair of phases.
SCENE_MODELS = ("gravity", "surface tension", "relaxation", "shifting", "stress viscosity")
# The pipeline's order: within each hook, models run in this order.
ORDER = ("gas law", "interface row", "wall pressure", "viscosity", "stress viscosity", "gravity",
         "surface tension",
         "liquid wall", "liquid boundary", "relaxation", "shifting")


def phases_present(cfg) -> tuple:
    """The kinds of neighbour the scene has: its regions' phases, walls, and the ambient
    (wherever there is a liquid, it may have a free surface)."""
    kinds = {r.phase for r in cfg.regions}
    if cfg.walls:
        kinds.add("wall")
    if "liquid" in kinds:
        kinds.add("ambient")
    return tuple(sorted(kinds))


# _KNOWN[a, b]: the table has an entry for the pair of phase codes (a, b)
_KNOWN = np.zeros((len(PHASE_CODES),) * 2, bool)
for _a, _b in INTERACTIONS:
    if _a in PHASE_CODES and _b in PHASE_CODES:
        _KNOWN[PHASE_CODES[_a], PHASE_CODES[_b]] = True


def check_pairs(phi, phj) -> None:
    """InputError when the neighbour list holds a pair of phases without a treatment
    (the liquid against a wall: to the liquid a wall would look like a free surface)."""
    bad = ~_KNOWN[phi, phj]
    if bad.any():
        names = {c: k for k, c in PHASE_CODES.items()}
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"a {names[int(phi[k])]} particle has a {names[int(phj[k])]} neighbour: "
                         "no treatment for that pair of phases")


def _viscosity(cfg, treatments: dict):
    from .viscosity import Viscosity
    partners: dict = {}
    stress = _stress_form(cfg)
    for (a, b), what in INTERACTIONS.items():
        if "viscosity" in what and a in cfg.phases and (a, b) in treatments:
            nu = cfg.phases[a].nu
            if stress and a == "liquid":     # the Laplacian's share of the stress form's nu
                nu *= STRESS_LAPLACIAN_SHARE
            code = PHASE_CODES[a]
            partners[code] = (nu, partners.get(code, (nu, ()))[1] + (PHASE_CODES[b],))
    cross = {}
    if cfg.physics.interface_viscosity:
        from .viscosity import interface_nu
        ph = cfg.phases
        for (a, b), what in treatments.items():
            if "interface viscosity" in what and a in ph and b in ph:
                cross[(PHASE_CODES[a], PHASE_CODES[b])] = interface_nu(
                    ph[a].nu * ph[a].rho, ph[b].nu * ph[b].rho, ph[a].rho)
    if not any(nu > 0 for nu, _ in partners.values()) and not any(cross.values()):
        return None
    gas = cfg.phases.get("gas")
    linear_free = (PHASE_CODES["gas"],) if gas is not None and gas.viscous_form == "corrected" \
        else ()
    return Viscosity(partners, cross, linear_free)


# With [phase.liquid] viscous_form = "stress" the liquid's nu is split: this share goes to the
# F_ab Laplacian (physics/viscosity.py, viscous_accel), the rest to the stress divergence
# (StressViscosity); in the bulk both are nu lap u, so the sum is the liquid's nu. Why a
# share: the stress form is built from first derivatives and does not see the lattice's
# odd-even mode, which the F_ab Laplacian damps; alone it let a drop at dx 0.05 turn
# unstable in its second period (docs/validation.md, section 21).
STRESS_LAPLACIAN_SHARE = 0.25


def _stress_form(cfg) -> bool:
    liq = cfg.phases.get("liquid")
    return liq is not None and liq.viscous_form == "stress" and liq.nu > 0


def _stress_viscosity(cfg, treatments: dict):
    from .viscosity import StressViscosity
    liq = cfg.phases.get("liquid")
    return (StressViscosity(liq.nu * (1.0 - STRESS_LAPLACIAN_SHARE), liq.rho, liq.nu)
            if _stress_form(cfg) else None)


def _surface_tension(cfg, treatments: dict):
    from .surface_tension import BodyForceTension, JumpTension
    st = cfg.surface_tension
    if st is None or st.sigma <= 0 or not {"liquid", "gas"} <= set(cfg.phases):
        return None
    rho_l, rho_g = cfg.phases["liquid"].rho, cfg.phases["gas"].rho
    if st.model == "jump":
        return JumpTension(st, rho_l, rho_g, at_interface=cfg.solver.boundary == "ghost")
    return BodyForceTension(st, rho_l, rho_g)


def _interface_row(cfg, treatments: dict):
    from .interface import INTERFACE_ROWS
    return INTERFACE_ROWS[cfg.solver.interface_row]() if cfg.solver.boundary == "ghost" else None


def _liquid_boundary(cfg, treatments: dict):
    from .interface import BOUNDARIES
    return BOUNDARIES[cfg.solver.boundary]()


def _gas_law(cfg, treatments: dict):
    from .gas import GasLaw
    return GasLaw(cfg.phases["gas"])


def _wall_pressure(cfg, treatments: dict):
    from .walls import WallPressure
    return WallPressure()


def _liquid_wall(cfg, treatments: dict):
    from .walls import LiquidWall
    return LiquidWall()


def _gravity(cfg, treatments: dict):
    from .gravity import Gravity
    return Gravity(cfg.physics.gravity) if cfg.physics.gravity is not None else None


# Under gravity the relaxation time, unless the scene sets one, is this many particle-scale
# gravity times sqrt(h/|g|). Why: a tank at rest given a 1e-3 m/s velocity noise went
# unstable at the default tau = 1 (its disturbance grew tenfold a second) and stayed at rest
# at 0.43 sqrt(h/|g|) (docs/validation.md, section 16).
GRAVITY_RELAXATION = 0.4


def relaxation_time(cfg) -> float:
    """``[solver] relaxation_time``, or under gravity (when the scene does not set it) the
    shorter of that and ``GRAVITY_RELAXATION sqrt(h / |g|)``."""
    tau = cfg.solver.relaxation_time
    set_here = "relaxation_time" in (cfg.raw.get("solver") or {})
    if cfg.physics.gravity is None or set_here:
        return tau
    g = math.sqrt(sum(c * c for c in cfg.physics.gravity))
    h = cfg.scene.h_factor * cfg.scene.dx
    return min(tau, GRAVITY_RELAXATION * math.sqrt(h / g)) if g > 0 else tau


# The projection's memory (physics/ppe_rows.py, assemble_rows' ``memory``) by dimension when
# the scene does not set ``[solver] divergence_time``. Why 0 in 2D: there it moved the
# validated scenes by less than their errors but lowered the coarse drop's frequency from
# -3.1% to -4.4% of Lamb's; in 3D, without it, the forced sphere lost half its compression at
# ten times the steps (docs/validation.md, section 23.4).
DIVERGENCE_TIME = {2: 0.0, 3: 0.1}


def divergence_time(cfg) -> float:
    """``[solver] divergence_time`` (``tau_d``), else :data:`DIVERGENCE_TIME` of the scene's
    dimension, at most a quarter of the relaxation time ``tau``.

    Why the cap: with the projection's memory the number density relaxes as a damped
    oscillator, ``e'' + e' / tau_d + e / (tau tau_d) = 0``, damping ratio
    ``sqrt(tau / tau_d) / 2``; ``tau_d <= tau / 4`` keeps it at least critically damped, so
    the relaxation does not ring (under gravity ``tau`` is short, :func:`relaxation_time`)."""
    tau_d = cfg.solver.divergence_time
    if tau_d is None:
        tau_d = DIVERGENCE_TIME.get(cfg.scene.dim, 0.0)
    tau = relaxation_time(cfg)
    return min(tau_d, 0.25 * tau) if math.isfinite(tau) else tau_d


def _relaxation(cfg, treatments: dict):
    from .ppe_rows import Relaxation
    tau = relaxation_time(cfg)
    return Relaxation(tau) if "liquid" in cfg.phases and math.isfinite(tau) else None


def _shifting(cfg, treatments: dict):
    from .shifting import Shifting
    return Shifting(cfg.shifting) if cfg.shifting is not None and "liquid" in cfg.phases \
        else None


FACTORIES: dict[str, Callable] = {
    "gas law": _gas_law, "interface row": _interface_row, "wall pressure": _wall_pressure,
    "viscosity": _viscosity, "stress viscosity": _stress_viscosity, "gravity": _gravity,
    "surface tension": _surface_tension,
    "liquid boundary": _liquid_boundary, "liquid wall": _liquid_wall, "relaxation": _relaxation,
    "shifting": _shifting,
}


def build_models(cfg) -> list:
    """The scene's models, in :data:`ORDER`: those the table gives the pairs of phases the
    scene has, and those its sections switch on. Treatments a scene does not need are not
    built, so they cost nothing."""
    kinds = phases_present(cfg)
    treatments = {pair: what for pair, what in INTERACTIONS.items()
                  if pair[0] in kinds and pair[1] in kinds}
    wanted = {t for what in treatments.values() for t in what} | set(SCENE_MODELS)
    models = []
    for key in ORDER:
        if key in wanted:
            m = FACTORIES[key](cfg, treatments)
            if m is not None:
                models.append(m)
    return models


__all__ = ["INTERACTIONS", "SCENE_MODELS", "ORDER", "build_models", "check_pairs",
           "phases_present", "GAS", "LIQUID", "WALL"]
