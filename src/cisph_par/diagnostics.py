"""Diagnostics of a running scene: bubble radius and pressure, energy, the liquid's area, two
interface-quality measures (mixing and roughness) and the surge front of a dam break.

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
``liquid_area``), paid at output times only. The outline rounds a box's corners over about a
kernel radius and pulls a convex curve in by ``(2/7) h^2`` times its curvature (Wendland C2),
so a closed 2D outline reads ``(2 pi / 7) h^2`` short, an annulus about right.

``front`` (choose it with ``[output] diagnostics = ["conservation", "front"]``) gives the
largest x and the largest height (last axis) of the liquid's outline: the extreme particle
coordinates plus ``dx/2``.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import GAS, LIQUID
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


# The liquid's area is sampled on a cell-centred grid of spacing s = dx / AREA_REFINE. Why 4:
# the sub-cell ramp (_inside_fraction) is exact where the outline is straight and c linear
# across a cell, and leaves about s^2 / (8 h) of area per unit outline where they are not
# (c's curvature across the outline, |c''/c'| <~ 1/h), i.e. s / 42 at h = 1.3 dx: well under
# the outline's own error (corners round over a kernel radius; a flat lattice edge reads
# c = 0.49, 0.01 dx inside the half spacing). Each halving of s costs 2^dim.
AREA_REFINE = 4
# Bounds on the temporaries of the area: sample points per slab of the grid (one float64
# array of about this size) and (particle, stencil point) pairs per chunk (~4 live arrays).
_AREA_SLAB = 1 << 21
_AREA_PAIRS = 1 << 18


def _sample_grid(sim: Simulation) -> tuple:
    """The domain's cell-centred sample grid: lower corner, spacing ``s`` and count ``N`` per
    axis; point ``i`` at ``lower + (i + 1/2) s``, ``s`` the nearest to ``dx / AREA_REFINE``
    that fits the domain (exactly that when the domain is a whole number of dx)."""
    lower = np.asarray(sim.cfg.domain.lower, float)
    length = np.asarray(sim.cfg.domain.upper, float) - lower
    n = np.maximum(np.rint(length * AREA_REFINE / sim.dx), 1).astype(np.int64)
    return lower, length / n, n


def _first_sample(y: np.ndarray, lower: np.ndarray, s: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Index of the first sample point at or above ``y`` per axis, clipped to ``[0, N]``
    (``y = -inf`` gives 0, ``+inf`` gives N). Every rank computes a shared cut alike, so the
    ranks' index ranges tile the grid."""
    with np.errstate(invalid="ignore"):
        return np.clip(np.ceil((y - lower) / s - 0.5), 0, n).astype(np.int64)


def _stencil(rc: float, s: np.ndarray) -> np.ndarray:
    """Offsets ``o`` (k, dim) from a particle's base sample ``floor(u)`` (``u`` its position in
    sample units, less 1/2) whose point can lie within ``rc``: the point is ``(o - frac) s``
    away with ``frac`` in [0, 1), at least ``max(o - 1, -o, 0) s`` per axis."""
    k = np.ceil(rc / s).astype(np.int64)
    axes = [np.arange(-kd, kd + 2) for kd in k]
    off = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(s))
    gap = np.maximum(np.maximum(off - 1, -off), 0) * s
    return off[np.sum(gap * gap, axis=1) < rc * rc]


def _splat(c: np.ndarray, first: np.ndarray, base: np.ndarray, frac: np.ndarray,
           weight: np.ndarray, off: np.ndarray, s: np.ndarray, kernel, h: float) -> None:
    """``c[i - first] += weight_b W(|x_i - x_b|)`` for every particle ``b`` and stencil point
    ``i = base_b + o``, all inside ``c`` (the caller pads it). The sample grid is regular, so
    it is its own cell list: a particle's neighbours are fixed offsets from its base sample,
    and the flat key of a pair is ``key(base_b) + key(o)``. Particles sorted by their base
    row make each chunk's bincount only a band of rows long."""
    strides = np.r_[np.cumprod(np.asarray(c.shape)[::-1])[::-1][1:], 1]
    flat, okey = c.reshape(-1), off @ strides
    step = max(_AREA_PAIRS // len(off), 1)
    for p0 in range(0, len(base), step):
        sl = slice(p0, p0 + step)
        key = ((base[sl] - first) @ strides)[:, None] + okey
        r2 = np.zeros(key.shape)
        for d in range(len(s)):          # loop over axes, vectorised over pairs
            r2 += ((off[:, d] - frac[sl, d, None]) * s[d]) ** 2
        w = kernel.w(np.sqrt(r2), h) * weight[sl, None]
        k0 = int(key.min())
        flat[k0:int(key.max()) + 1] += np.bincount((key - k0).ravel(), weights=w.ravel())


def _inside_fraction(c: np.ndarray) -> np.ndarray:
    """Share of each interior sample's cell where ``c >= 1/2``, from ``c`` padded by one sample
    on every side: ``clip(1/2 + (c - 1/2) / D, 0, 1)``, ``D = sum_d |c(i + e_d) - c(i - e_d)| / 2``
    (``sum_d s_d |dc/dx_d|`` by central differences: the change of ``c`` across the cell along
    its gradient, so a flat outline along an axis is placed exactly). The ramp makes the area
    move smoothly with the outline instead of in steps of a row of samples (a plain count of
    ``c >= 1/2`` jumps by 2% when a 0.5 x 1 box at dx 0.05 moves); ``D = 0`` falls back to it."""
    dim = c.ndim
    core = (slice(1, -1),) * dim
    D = np.zeros(c[core].shape)
    for d in range(dim):
        hi = tuple(slice(2, None) if k == d else slice(1, -1) for k in range(dim))
        lo = tuple(slice(None, -2) if k == d else slice(1, -1) for k in range(dim))
        D += 0.5 * np.abs(c[hi] - c[lo])
    e = c[core] - 0.5
    ramp = np.divide(e, D, out=np.where(e >= 0, np.inf, -np.inf), where=D > 0)
    return np.clip(0.5 + ramp, 0.0, 1.0)


def liquid_area(sim: Simulation) -> float:
    """The liquid's area (volume in 3D): the measure of ``{x : c(x) >= 1/2}``,
    ``c(x) = sum_{b liquid} V_b W(|x - x_b|, h) / sigma0``, ``V_b = m_b / rho_b``, ``sigma0``
    the full-lattice Shepard sum (``sim.lc_liq``). ``c`` is 1 inside the liquid and crosses
    1/2 about half a spacing past a flat lattice's last row, so this is the area inside the
    liquid's outline: it grows when the liquid spreads, whatever its particles' volumes.

    Sampled at the cell centres of a grid of spacing ``s ~ dx / AREA_REFINE`` over the domain
    (:func:`_sample_grid`); area = ``prod(s) * sum_i f_i``, ``f_i`` the share of cell ``i``
    with ``c >= 1/2`` by a linear ramp (:func:`_inside_fraction`; 0 or 1 away from the
    outline). Each rank sums the points in its own box ``lo <= x < hi`` within ``rc`` of its
    liquid (owned + ghost: the halo reaches ``rc + skin`` past the box, so ``c`` is complete
    there), slab by slab along axis 0; the sums are reduced over ranks. Collective.

    Cost, one rank: on planar_rp_1000 0.9 of a time step at dx 0.1 (8 ms against 9 ms) and
    at dx 0.05 (24 ms against 28 ms); on a 3D liquid layer of 2000 particles 8 steps
    (0.57 s against 0.07 s: 64 samples per particle volume, ~6000 in a kernel support)."""
    from mpi4py import MPI
    parts = sim.parts
    liq = parts.phase[:parts.n] == LIQUID
    x = parts.x[:parts.n][liq]
    lower, s, n = _sample_grid(sim)
    total = 0.0
    if len(x):
        r = sim.comm.rank
        i0 = np.maximum(_first_sample(sim.dec.lo[r], lower, s, n),
                        _first_sample(x.min(axis=0) - sim.rc, lower, s, n))
        i1 = np.minimum(_first_sample(sim.dec.hi[r], lower, s, n),
                        _first_sample(x.max(axis=0) + sim.rc, lower, s, n))
        weight = parts.m[:parts.n][liq] / parts.rho[:parts.n][liq] / sim.lc_liq["sigma0"]
        total = _slab_sum(x, weight, i0, i1, lower, s, sim)
    return float(sim.comm.allreduce(total, MPI.SUM)) * float(np.prod(s))


def _slab_sum(x: np.ndarray, weight: np.ndarray, i0: np.ndarray, i1: np.ndarray,
              lower: np.ndarray, s: np.ndarray, sim: Simulation) -> float:
    """Sum of :func:`_inside_fraction` over the samples ``i0 <= i < i1``, in slabs of rows
    along axis 0. ``c`` is evaluated one sample past each slab's faces (for the ramp), in an
    array padded by a stencil's width so that every particle reaching the slab fits."""
    if np.any(i1 <= i0):
        return 0.0
    u = (x - lower) / s - 0.5
    base = np.floor(u).astype(np.int64)
    order = np.argsort(base[:, 0], kind="stable")
    base, frac, weight = base[order], (u - base)[order], weight[order]
    off = _stencil(sim.rc, s)
    omin, omax = off.min(axis=0), off.max(axis=0)
    pad = omax - omin
    rows = max(int(_AREA_SLAB // np.prod(i1[1:] - i0[1:] + 2 + 2 * pad[1:])) - 2, 1)
    total = 0.0
    for a in range(int(i0[0]), int(i1[0]), rows):
        lo = np.r_[a, i0[1:]] - 1                       # the samples c is needed at: lo..hi
        hi = np.r_[min(a + rows, int(i1[0])), i1[1:]]
        p0 = np.searchsorted(base[:, 0], lo[0] - omax[0], side="left")
        p1 = np.searchsorted(base[:, 0], hi[0] - omin[0], side="right")
        b = base[p0:p1]
        near = np.all((b + omax >= lo) & (b + omin <= hi), axis=1)
        c = np.zeros(hi - lo + 1 + 2 * pad)
        _splat(c, lo - pad, b[near], frac[p0:p1][near], weight[p0:p1][near], off, s,
               sim.kernel, sim.h)
        inner = tuple(slice(p, p + m + 1) for p, m in zip(pad, hi - lo))
        total += float(np.sum(_inside_fraction(c[inner])))
    return total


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


# The diagnostics a scene may choose (``[output] diagnostics``): name -> (measure, the
# series.csv columns it gives). A new scene class (a drop, a rising bubble) adds one function
# and one entry here, and its name to config.DIAGNOSTIC_NAMES (which checks the scene file).
DIAGNOSTICS = {
    "bubble": (_bubble, ("R", "P_B", "gas_volume", "roughness")),
    "conservation": (_conservation, ("kinetic_energy", "liquid_volume_drift", "liquid_area",
                                     "mixing", "gas_umax")),
    "front": (_front, ("front_x", "front_height")),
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
