"""The compressible gas: density and the isothermal equation of state (paper eq. 5)."""
from __future__ import annotations

import numpy as np

from .. import GAS
from . import PairGeom
from .model import Model


def gas_density(g: PairGeom, m: np.ndarray, vol: np.ndarray, w0: float,
                sigma0: float, kernel=None) -> np.ndarray:
    """Gas-only summation, corrected for the kernel volume the non-gas neighbours take.

    ``rho_a = (m_a W(0) + sum_{b gas} m_b W_ab) / (sigma_0 - sum_{b non-gas} V_b W_ab)``, with
    ``sigma_0 = sum_b V_b W_ab`` over a full lattice (self included). Why not the paper's
    options: summation over all phases, and continuity, both read the gas next to the wall and
    the liquid low by a fixed fraction, independent of ``dx``, a sizeable part of the
    over-pressure that drives the slab. Dividing by the kernel fraction the gas actually fills
    removes that bias (docs/method.md, "Gas density"; docs/validation.md, "The summed gas
    density under compression"). Returned for every owned particle; only gas rows are
    meaningful.

    ``kernel`` (optional, ``(kernel, h)``; ``w0`` and ``sigma0`` must match it): a separate
    density kernel, evaluated in the sum. Why: a sum's lattice error changes with the spacing,
    so the summed density does not follow a compression exactly, and the factor by which it
    follows is the gas's stiffness. Of the three kernels the quintic spline follows it most closely
    (docs/validation.md, "The summed gas density under compression"). See
    :func:`density_kernel`.
    """
    from ..pairloops import gas_density_sums
    n = g.n_owned
    k, h = kernel if kernel is not None else (None, 1.0)
    own, other = gas_density_sums(g.i, g.j, g.phi, g.phj, GAS, m, vol, g.w, g.r,
                                  -1 if k is None else k.shape_id,
                                  1.0 if k is None else k.sigma(h), h, n)
    num = m[:n] * w0 + own
    return num / np.maximum(sigma0 - other, 0.05 * sigma0)


def density_kernel(name: str, dim: int, rc: float):
    """The gas's density kernel: ``name`` with its smoothing length set so that its support is
    the momentum kernel's cut-off ``rc`` (the same pair list serves both). Returns
    ``(kernel, h)``."""
    from ..kernels import get_kernel
    k = get_kernel(name, dim)
    return k, rc / k.support


def isothermal_pressure(rho: np.ndarray, c: float) -> np.ndarray:
    """Eq. 5: ``p = rho c^2``. The paper's gas is isothermal, so its pressure is proportional
    to its density, ``c`` the isothermal sound speed."""
    return rho * (c * c)


class GasLaw(Model):
    """The compressible gas: its density (:func:`gas_density`) and eq. 5, ``p = rho c^2``, on
    every owned gas particle, sent to the ghosts; the acoustic time-step limit
    ``cfl h / (c + |u|_max)`` (``time.acoustic_cfl`` when set, else ``time.cfl``); and the
    mass calibration that makes a fresh gas start at ``rho``.

    The density kernel is the phase's ``density_kernel`` (its support the momentum kernel's
    cut-off, so one pair list serves both), or the scene's kernel (``"scene"``)."""

    name = "gas law"
    substep = True
    sends = {"state": ("rho", "p")}

    def __init__(self, phase) -> None:
        self.c, self.rho0 = phase.c, phase.rho
        self.kernel_name, self.calibrate = phase.density_kernel, phase.calibrate_mass
        self.rho_kernel = None

    def setup(self, sim) -> None:
        from ..scene import lattice_constants
        self.sigma0 = sim.lc_gas["sigma0"]
        if self.kernel_name != "scene":
            k, h = density_kernel(self.kernel_name, sim.dim, sim.rc)
            self.rho_kernel = (k, h, float(k.w(0.0, h)),
                               lattice_constants(k, h, sim.dx, sim.dim, sim.gas_lattice)["sigma0"])

    def dt_limits(self, sim, umax: float) -> dict:
        t = sim.cfg.time
        cfl = t.cfl if t.acoustic_cfl is None else t.acoustic_cfl
        return {"acoustic": cfl * sim.h / (self.c + umax)}

    def summed_density(self, sim, g: PairGeom, vol: np.ndarray) -> np.ndarray:
        """:func:`gas_density` with the scene's kernel or the gas's own density kernel."""
        if self.rho_kernel is None:
            return gas_density(g, sim.parts.m, vol, sim.w0, self.sigma0)
        k, h, w0, sigma0 = self.rho_kernel
        return gas_density(g, sim.parts.m, vol, w0, sigma0, (k, h))

    def state(self, sim, st) -> None:
        parts, n = sim.parts, sim.parts.n_owned
        gas = parts.phase[:n] == GAS
        rho = self.summed_density(sim, st.g, parts.m / parts.rho)
        parts.rho[:n][gas] = rho[gas]
        parts.p[:n][gas] = isothermal_pressure(rho[gas], self.c)

    def calibrate_mass(self, sim, sweeps: int = 200, tol: float = 1e-10) -> None:
        """Scale each gas particle's mass so that its summed density is the phase's ``rho``
        (under gravity its stratified start, field ``rho_target``): ``m_a <- m_a rho_0 / rho_a``, repeated until the largest deviation is below ``tol`` (or
        ``sweeps`` passes; collective).

        Why: the summation of a ring packing, or of a lattice-filled circle's staircase, is not
        the staggered lattice's whose sum divides it: uncalibrated, the rings at the interface
        and at the centre start off ``rho_0``, so the bubble starts out of equilibrium and rings
        (docs/validation.md, "The circular bubble: starting in equilibrium")."""
        from mpi4py import MPI
        parts, n = sim.parts, sim.parts.n_owned
        gas = parts.phase[:n] == GAS
        # under gravity each particle's own stratified start (scene.stratified_gas)
        target = parts.f["rho_target"][:n][gas] if "rho_target" in parts.f else self.rho0
        g = sim.geom()
        for _ in range(sweeps):
            rho = self.summed_density(sim, g, parts.m / parts.rho)[gas]
            dev = sim.comm.allreduce(float(np.max(np.abs(rho / target - 1.0)))
                                     if rho.size else 0.0, op=MPI.MAX)
            if dev < tol:
                break
            parts.m[:n][gas] *= target / rho
            sim.halo.update(parts, ["m"])
