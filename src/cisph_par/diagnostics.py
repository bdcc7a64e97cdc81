"""Diagnostics of a running scene: bubble radius and pressure, energy, the liquid's area, two
interface-quality measures (mixing and roughness), the surge front of a dam break, and the
position, speed and shape of a rising bubble or an oscillating drop.

All are global (reduced over ranks). Most are sums over owned particles and passes over the
current pair list (the phase fractions of each kernel support, the interface particles).

The liquid's area (volume in 3D, :func:`liquid_area`) is the area inside its outline: the
measure of ``{x : c(x) >= 1/2}``, ``c(x) = sum_{b liquid} V_b W(|x - x_b|, h) / sigma0``
(``V_b = m_b / rho_b``, ``W`` the scene's kernel, ``sigma0`` its full-lattice Shepard sum),
which on a flat lattice edge lies half a spacing past the last row. It is sampled at the cell
centres of a grid of spacing ``dx / AREA_REFINE`` over the domain, each sample counting the
share of its cell where ``c >= 1/2`` (a linear ramp in ``c`` across the cell, so the area
moves smoothly with the outline); each rank samples its own box near its liquid, with its
owned and ghost particles, and the sums are reduced. Its cost is ``AREA_REFINE^dim`` samples
per particle volume, each a kernel sum: about one time step in 2D, several in 3D (see
``outline.liquid_area``), paid at output times only. The outline rounds a box's corners over about a
kernel radius and pulls a convex curve in by ``(2/7) h^2`` times its curvature (Wendland C2),
so a closed 2D outline reads ``(2 pi / 7) h^2`` short, an annulus about right.

``front`` (choose it with ``[output] diagnostics = ["conservation", "front"]``) gives the
largest x and the largest height (last axis) of the liquid's outline: the extreme particle
coordinates plus ``dx/2``.

``rising`` (the gas) and ``drop`` (the liquid) give a body's centroid, its mean velocity along
the last axis, its circularity and its mode-2 deformation (:func:`_shape`).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import GAS, LIQUID
from .outline import AREA_REFINE, body_outline, liquid_area  # noqa: F401 (AREA_REFINE: public)
from .physics import PairGeom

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


def slab_radius(sim: Simulation) -> float:
    """The planar bubble's ``R`` from where its liquid slab is: the liquid's mean height less
    half its thickness ``H = R_inf - R0`` and the gas region's floor,
    ``R = mean(y_liq) - H/2 - y_floor``; NaN without a liquid or a box-shaped gas region.

    Why from the liquid, not from the gas's volumes ``sum m/rho``: the slab is rigid, so its
    mean height moves exactly with the interface, whatever the gas's summed densities read; next
    to side walls the calibration of the gas masses changes those volumes by 0.1% of the gas
    (docs/validation.md, section 16)."""
    from mpi4py import MPI
    parts, n = sim.parts, sim.parts.n_owned
    liq = parts.phase[:n] == LIQUID
    ref = sim.cfg.reference
    boxes = [r.shape for r in sim.cfg.regions if r.phase == "gas" and r.shape.type == "box"]
    ysum, nliq = sim.comm.allreduce(np.array([np.sum(parts.x[:n][liq, -1]),
                                              np.count_nonzero(liq)], float), MPI.SUM)
    if not nliq or not boxes or ref.R_inf is None:
        return float("nan")
    floor = min(b.lower[-1] for b in boxes)
    return ysum / nliq - 0.5 * (ref.R_inf - ref.R0) - floor


def _bubble(sim: Simulation, geom: PairGeom) -> dict:
    """The gas's area (volume in 3D), the radius: by the reference's geometry from that area
    (:func:`radius_from_area`), the planar one from its slab (:func:`slab_radius`), its mean
    pressure ``P_B``, and :func:`roughness`."""
    from mpi4py import MPI
    parts, n = sim.parts, sim.parts.n_owned
    gas = parts.phase[:n] == GAS
    vol = parts.m[:n][gas] / parts.rho[:n][gas]
    area, psum, ngas = sim.comm.allreduce(
        np.array([np.sum(vol), np.sum(parts.p[:n][gas]), np.count_nonzero(gas)]), MPI.SUM)
    model = sim.cfg.reference.model
    if model == "rp_planar" and ngas:
        R = slab_radius(sim)
    else:
        R = radius_from_area(model, area, sim.cfg.domain) if ngas else float("nan")
    return {"R": R,
            "P_B": psum / ngas if ngas else float("nan"), "gas_volume": area,
            "roughness": roughness(sim, geom)}


def _conservation(sim: Simulation, geom: PairGeom) -> dict:
    """Kinetic energy, the liquid's area (volume in 3D) inside its outline (:func:`liquid_area`,
    given as ``liquid_area`` and as ``liquid_volume``, from which the runner makes
    ``liquid_volume_drift``, the change relative to the first output row), ``mixing`` and
    the largest gas speed component. The area follows the outline: it grows when the
    liquid spreads and stays put under a rigid motion (a free fall)."""
    from mpi4py import MPI
    parts, n, comm = sim.parts, sim.parts.n_owned, sim.comm
    ph = parts.phase[:n]
    gas, liq = ph == GAS, ph == LIQUID
    ke = 0.5 * np.sum(parts.m[:n] * np.sum(parts.v[:n] ** 2, axis=1) * (ph != 2))
    mixed = (gas | liq) & (other_phase_fraction(parts, geom) > MIXED_FRACTION)
    ke, nmix, nfluid = comm.allreduce(
        np.array([ke, np.count_nonzero(mixed), np.count_nonzero(gas | liq)]), MPI.SUM)
    vmax_gas = comm.allreduce(float(np.max(np.abs(parts.v[:n][gas]), initial=0.0)), MPI.MAX)
    area = liquid_area(sim)
    return {"liquid_volume": area, "liquid_area": area, "kinetic_energy": ke,
            "mixing": nmix / nfluid if nfluid else 0.0, "gas_umax": vmax_gas}


def _front(sim: Simulation, geom: PairGeom) -> dict:
    """The surge front of a dam break: ``front_x``, the largest x (axis 0) the liquid's outline
    reaches, i.e. its largest particle x plus ``dx/2`` (the outline sits half a spacing past
    the last row, as in :func:`liquid_area`), and ``front_height``, the same along the last
    axis; NaN without liquid. Along a periodic axis 0 ``front_x`` only says the liquid spans
    it. Collective (a MAX over ranks)."""
    from mpi4py import MPI
    parts, n = sim.parts, sim.parts.n_owned
    x = parts.x[:n][parts.phase[:n] == LIQUID]
    top = np.max(x[:, [0, -1]], axis=0) if len(x) else np.full(2, -np.inf)
    out = np.empty(2)
    sim.comm.Allreduce(np.ascontiguousarray(top, float), out, MPI.MAX)
    out = np.where(np.isfinite(out), out + 0.5 * sim.dx, np.nan)
    return {"front_x": float(out[0]), "front_height": float(out[1])}


def _shape(sim: Simulation, phase: int) -> dict:
    """Where a phase's body is and its shape (Hysing et al. 2009, sec. 4.1, for a bubble):

    - ``centroid_x``, ``centroid_y``: ``sum V_b x_b / sum V_b`` over the phase's particles
      (``centroid_y`` along the last axis, the height);
    - ``rise_velocity``: ``sum V_b u_b / sum V_b``, the last component;
    - ``circularity``: ``pi d_a / P_b``, ``d_a = 2 sqrt(A / pi)`` the diameter of the circle of
      the body's area ``A`` and ``P_b`` its perimeter, both of its outline against the other
      fluid (:func:`outline.body_outline`); 1 for a circle, less otherwise; NaN in 3D;
    - ``deformation``: ``(I_xx - I_yy) / (I_xx + I_yy)``, ``I_kk = sum V_b (x_bk - xc_k)^2`` (the
      first and last axes), which for ``r = R (1 + e cos 2 theta)`` is ``2 e`` to first order
      (``I_xx - I_yy = pi e R^4``, ``I_xx + I_yy = pi R^4 / 2``): the mode-2 oscillation's
      amplitude.

    All sums are over every particle of the phase (several bodies count as one).
    ``V = m / rho``. Collective."""
    from mpi4py import MPI
    parts, n = sim.parts, sim.parts.n_owned
    sel = parts.phase[:n] == phase
    vol = parts.m[:n][sel] / parts.rho[:n][sel]
    x, v = parts.x[:n][sel], parts.v[:n][sel]
    dim = sim.dim
    s1 = sim.comm.allreduce(np.r_[np.sum(vol), vol @ x, vol @ v[:, -1]], MPI.SUM)
    if s1[0] <= 0:
        return dict.fromkeys(_SHAPE_COLUMNS, float("nan"))
    xc = s1[1:1 + dim] / s1[0]
    d = x - xc
    ixx, iyy = sim.comm.allreduce(np.array([vol @ d[:, 0] ** 2, vol @ d[:, -1] ** 2]), MPI.SUM)
    area, perimeter = body_outline(sim, phase)
    circ = (math.pi * 2.0 * math.sqrt(area / math.pi) / perimeter
            if dim == 2 and perimeter > 0 else float("nan"))
    return {"centroid_x": float(xc[0]), "centroid_y": float(xc[-1]),
            "rise_velocity": float(s1[-1] / s1[0]), "circularity": circ,
            "deformation": float((ixx - iyy) / (ixx + iyy)) if ixx + iyy > 0 else 0.0}


def _rising(sim: Simulation, geom: PairGeom) -> dict:
    """:func:`_shape` of the gas (a rising bubble)."""
    return _shape(sim, GAS)


def _drop(sim: Simulation, geom: PairGeom) -> dict:
    """:func:`_shape` of the liquid (an oscillating drop)."""
    return _shape(sim, LIQUID)


_SHAPE_COLUMNS = ("centroid_x", "centroid_y", "rise_velocity", "circularity", "deformation")

# The diagnostics a scene may choose (``[output] diagnostics``): name -> (measure, the
# series.csv columns it gives). A new scene class (a drop, a rising bubble) adds one function
# and one entry here, and its name to config.DIAGNOSTIC_NAMES (which checks the scene file).
DIAGNOSTICS = {
    "bubble": (_bubble, ("R", "P_B", "gas_volume", "roughness")),
    "conservation": (_conservation, ("kinetic_energy", "liquid_volume_drift", "liquid_area",
                                     "mixing", "gas_umax")),
    "front": (_front, ("front_x", "front_height")),
    "rising": (_rising, _SHAPE_COLUMNS),
    "drop": (_drop, _SHAPE_COLUMNS),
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
