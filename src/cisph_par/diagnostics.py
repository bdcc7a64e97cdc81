"""Diagnostics of a running scene: bubble radius and pressure, energy, liquid volume, and two
interface-quality measures, mixing and roughness.

All are global (reduced over ranks) and cheap: sums over owned particles, plus passes over the
current pair list (the liquid's number density, the phase fractions of each kernel support and
the interface particles).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import GAS, LIQUID
from .physics import PairGeom
from .physics.ppe_rows import liquid_number_density

if TYPE_CHECKING:
    from .integrator import Simulation
    from .particles import Particles

# A fluid particle is "mixed" when more than this share of its kernel support (volume-weighted,
# itself left out) is the other phase. Why 0.75: on the 2D lattices of the scenes in config/
# no ordered interface row reaches it (a flat interface's first row reads 0.32, a circular
# bubble's at most 0.61 for R0 >= 3 dx; curvature lifts its outer row above 0.5), while a gas
# particle moved half a spacing out of the circle reads 0.68 or more. Below R0 = 3 dx
# an ordered row can pass it. The calibration: docs/validation.md, "Mixing and roughness".
MIXED_FRACTION = 0.75
# Interface particles: gas particles with a liquid particle closer than this many dx. The kernel
# support (2.6 dx at h = 1.3 dx) reaches the second gas row. On the initial lattices the nearest
# liquid particle of a gas particle is at 1 or 1.118 dx (the row facing the liquid), or at
# 1.414, 1.5, 1.8, 2 dx or more (rows behind it, including the inner corners of the circle's
# staircase); 1.25 dx splits that gap.
INTERFACE_GAP = 1.25
_SPHERICAL = ("rp_circular", "rp_spherical", "rp_spherical_shell")


def radius_from_area(model: str, area: float, domain) -> float:
    """Bubble radius from the gas area/volume, by the reference's geometry.

    Planar: ``R = A / width`` (width: the product of the extents of all but the last axis, as
    the paper); circular: ``R = sqrt(A / pi)``; spherical: ``R = (3 V / 4 pi)^(1/3)``.
    """
    if model in ("rp_circular",):
        return math.sqrt(area / math.pi)
    if model in ("rp_spherical", "rp_spherical_shell"):
        return (3.0 * area / (4.0 * math.pi)) ** (1.0 / 3.0)
    width = float(np.prod(np.asarray(domain.upper[:-1]) - np.asarray(domain.lower[:-1])))
    return area / width


def other_phase_fraction(parts: Particles, geom: PairGeom) -> np.ndarray:
    """Per owned particle: ``sum_{j other phase} V_j W_ij / sum_j V_j W_ij`` over the kernel
    support, ``j != i``, all phases (walls included) in the denominator; ``V = m / rho``.

    "Other" is liquid for a gas particle and gas for a liquid one (0 for walls and for a particle
    without neighbours). Pairs of the skin-padded list beyond the support have ``W = 0``.
    """
    vol_w = parts.m[geom.j] / parts.rho[geom.j] * geom.w
    ph_i = parts.phase[geom.i]
    other = ((ph_i == GAS) & (geom.phj == LIQUID)) | ((ph_i == LIQUID) & (geom.phj == GAS))
    return geom.sum(np.where(other, vol_w, 0.0)) / np.maximum(geom.sum(vol_w), 1e-300)


def interface_gas(parts: Particles, geom: PairGeom, dx: float) -> np.ndarray:
    """Mask of the owned gas particles with a liquid particle (owned or ghost) closer than
    ``INTERFACE_GAP * dx``: the gas row that faces the liquid."""
    n = geom.n_owned
    near = (geom.phj == LIQUID) & (geom.r < INTERFACE_GAP * dx)
    return (parts.phase[:n] == GAS) & (np.bincount(geom.i, weights=near, minlength=n) > 0)


def roughness(sim: Simulation, geom: PairGeom) -> float:
    """RMS deviation of the interface particles (:func:`interface_gas`) from the fitted
    interface, over ``dx``; NaN without interface particles or for another reference model.

    Circular (and spherical) references: the centre is the centroid of all gas particles, the
    fitted radius the mean distance ``d`` of the interface particles from it, and the value
    ``sqrt(mean (d - mean d)^2) / dx``. Planar: the same with ``d`` the last coordinate (the
    fitted interface is the plane at the mean height). Collective; sums reduced over ranks.

    An ordered flat interface reads 0, a ring-filled circle 0 before its settling, a
    lattice-filled circle the spread of its staircase (the values at t = 0:
    docs/validation.md, "Mixing and roughness"). A gas particle that sinks more than
    about 0.13 dx behind the row facing the liquid leaves the interface set rather than
    adding to the deviation; a gas particle deep in the liquid (see ``mixing``) is in the
    set and adds its full distance.
    ``INTERFACE_GAP`` is calibrated on 2D lattices.
    """
    from mpi4py import MPI
    parts, n, comm, dx = sim.parts, sim.parts.n_owned, sim.comm, sim.dx
    model = sim.cfg.reference.model
    if model not in _SPHERICAL and model != "rp_planar":
        return float("nan")
    x = parts.x[:n]
    if model in _SPHERICAL:
        gas = parts.phase[:n] == GAS
        s = comm.allreduce(np.append(np.sum(x[gas], axis=0), np.count_nonzero(gas)), MPI.SUM)
        centre = s[:-1] / max(s[-1], 1.0)
        d = np.linalg.norm(x[interface_gas(parts, geom, dx)] - centre, axis=1)
    else:
        d = x[interface_gas(parts, geom, dx), -1]
    total, count = comm.allreduce(np.array([np.sum(d), d.size], float), MPI.SUM)
    if count == 0:
        return float("nan")
    var = comm.allreduce(float(np.sum((d - total / count) ** 2)), MPI.SUM) / count
    return math.sqrt(var) / dx


def _bubble(sim: Simulation, geom: PairGeom) -> dict:
    """The gas's area (volume in 3D), the radius it gives by the reference's geometry
    (:func:`radius_from_area`), its mean pressure ``P_B``, and :func:`roughness`."""
    from mpi4py import MPI
    parts, n = sim.parts, sim.parts.n_owned
    gas = parts.phase[:n] == GAS
    vol = parts.m[:n][gas] / parts.rho[:n][gas]
    area, psum, ngas = sim.comm.allreduce(
        np.array([np.sum(vol), np.sum(parts.p[:n][gas]), np.count_nonzero(gas)]), MPI.SUM)
    model = sim.cfg.reference.model
    return {"R": radius_from_area(model, area, sim.cfg.domain) if ngas else float("nan"),
            "P_B": psum / ngas if ngas else float("nan"), "gas_volume": area,
            "roughness": roughness(sim, geom)}


def _conservation(sim: Simulation, geom: PairGeom) -> dict:
    """Kinetic energy, the liquid's volume (the sum of each liquid particle's ``1 / sigma``,
    its liquid-only number density), ``mixing`` and the largest gas speed component."""
    from mpi4py import MPI
    parts, n, comm = sim.parts, sim.parts.n_owned, sim.comm
    ph = parts.phase[:n]
    gas, liq = ph == GAS, ph == LIQUID
    ke = 0.5 * np.sum(parts.m[:n] * np.sum(parts.v[:n] ** 2, axis=1) * (ph != 2))
    sig_l = liquid_number_density(geom, sim.w0)
    mixed = (gas | liq) & (other_phase_fraction(parts, geom) > MIXED_FRACTION)
    vliq, ke, nmix, nfluid = comm.allreduce(
        np.array([np.sum(1.0 / sig_l[liq]), ke, np.count_nonzero(mixed),
                  np.count_nonzero(gas | liq)]), MPI.SUM)
    vmax_gas = comm.allreduce(float(np.max(np.abs(parts.v[:n][gas]), initial=0.0)), MPI.MAX)
    return {"liquid_volume": vliq, "kinetic_energy": ke,
            "mixing": nmix / nfluid if nfluid else 0.0, "gas_umax": vmax_gas}


# The diagnostics a scene may choose (``[output] diagnostics``): name -> (measure, the
# series.csv columns it gives). A new scene class (a drop, a front, a rising bubble) adds one
# function and one entry.
DIAGNOSTICS = {
    "bubble": (_bubble, ("R", "P_B", "gas_volume", "roughness")),
    "conservation": (_conservation, ("kinetic_energy", "liquid_volume_drift", "mixing",
                                     "gas_umax")),
}


def measure(sim: Simulation, geom: PairGeom | None = None, names: tuple = tuple(DIAGNOSTICS)
            ) -> dict:
    """One row of the diagnostics ``names`` (collective: every rank must call it).

    ``mixing``: the fraction of the fluid (gas + liquid) particles that are mixed, i.e. whose
    :func:`other_phase_fraction` exceeds ``MIXED_FRACTION`` (a gas particle mostly surrounded
    by liquid, or a liquid particle mostly surrounded by gas); 0 for every ordered initial
    scene in ``config/``. Normalised by all fluid particles, so in the circular scenes one mixed
    particle reads 1/715 at dx 0.1 and 1/2826 at dx 0.05. ``roughness``: :func:`roughness`.
    """
    if geom is None:
        geom = sim.geom()
    out: dict = {}
    for name in names:
        out.update(DIAGNOSTICS[name][0](sim, geom))
    return out
