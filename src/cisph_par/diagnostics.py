"""Diagnostics of a running scene: bubble radius and pressure, energy, liquid volume, mixing.

All are global (reduced over ranks) and cheap: sums over owned particles, plus one pass over
the current pair list for the liquid's number density.
"""
from __future__ import annotations

import math

import numpy as np

from . import GAS, LIQUID
from .physics.ppe_rows import liquid_number_density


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


def measure(sim, geom=None) -> dict:
    """One row of diagnostics (collective: every rank must call it)."""
    from mpi4py import MPI
    parts, n, comm = sim.parts, sim.parts.n_owned, sim.comm
    ph = parts.phase[:n]
    gas, liq = ph == GAS, ph == LIQUID
    vol = parts.m[:n] / parts.rho[:n]
    ke = 0.5 * np.sum(parts.m[:n] * np.sum(parts.v[:n] ** 2, axis=1) * (ph != 2))
    if geom is None:
        geom = sim._geom()
    liq_j = geom.phj == LIQUID
    sig_l = liquid_number_density(geom, sim.w0)
    allv = parts.m[geom.j] / parts.rho[geom.j] * geom.w
    frac_l = geom.sum(np.where(liq_j, allv, 0.0)) / np.maximum(geom.sum(allv), 1e-300)
    local = np.array([np.sum(vol[gas]), np.sum(parts.p[:n][gas]), np.count_nonzero(gas),
                      np.sum(1.0 / sig_l[liq]), ke, np.count_nonzero(gas & (frac_l > 0.5)),
                      np.max(np.abs(parts.v[:n][gas]), initial=0.0)])
    tot = comm.allreduce(local[:6], MPI.SUM)
    vmax_gas = comm.allreduce(local[6], MPI.MAX)
    area, psum, ngas, vliq, ke, nmix = tot
    model = sim.cfg.reference.model
    return {"R": radius_from_area(model, area, sim.cfg.domain) if ngas else float("nan"),
            "P_B": psum / ngas if ngas else float("nan"), "gas_volume": area,
            "liquid_volume": vliq, "kinetic_energy": ke,
            "mixing": nmix / ngas if ngas else 0.0, "gas_umax": vmax_gas}
