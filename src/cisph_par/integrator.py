"""The CI-SPH time step (DESIGN.md, "One step"), and its time-step control.

Data flows one way through a step::

    neighbours (Verlet list, rebuilt when a particle moved half the skin: migration, halo)
    -> gas density and p = rho c^2 (eq. 5) -> wall pressure
    -> liquid predictor u* (viscosity, body force)
    -> PPE (eqs. 3-4) for the owned liquid rows, gas as Dirichlet values, P_inf at the surface
    -> pressure accelerations (eq. 1 gas, eq. 6 liquid) -> u^{n+1}, x^{n+1}

The neighbour list is built with a skin (``rc + skin``) and kept while every particle has
moved less than half the skin; in between, only positions and the fields a step needs travel
to the ghosts. Kernel values beyond ``rc`` are zero, so the padded list gives the same sums.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import GAS, LIQUID, WALL
from .config import Config
from .errors import UnstableRun
from .kernels import get_kernel
from .neighbors import build_pairs
from .parallel import build_halo, distribute, migrate
from .physics import PairGeom, make_geom
from .physics.boundary import (boundary_tables, curvature_at_interface, interface_average,
                               bulk_gas_pressure, interface_distance, interface_gas_pressure,
                               liquid_boundary)
from .physics.gas import density_kernel, gas_density, isothermal_pressure
from .physics.pressure import pressure_accel
from .physics.shifting import shift_displacement
from .physics.surface_tension import adami_accel, capillary_dt, csf_accel
from .physics.ppe_rows import assemble_rows, density_relaxation, liquid_number_density
from .physics.viscosity import pair_viscosity, viscous_accel
from .physics.walls import wall_pressure
from .rp import AmbientPressure
from .scene import build, lattice

HALO_FIELDS = ("x", "v", "m", "rho", "p", "phase", "gid")


def lattice_constants(kernel, h: float, dx: float, dim: int, kind: str) -> dict:
    """Full-support lattice sums: moment ``m``, ``g_full = sum V |F|``, ``sigma0 = sum V W``."""
    rc = kernel.support * h
    k = int(math.ceil(rc / dx)) + 2
    pts = lattice([-k * dx] * dim, [k * dx] * dim, dx, kind, origin=[-k * dx] * dim)
    centre = pts[np.argmin(np.sum(pts ** 2, axis=1))]
    rij = centre - pts
    r = np.sqrt(np.sum(rij ** 2, axis=1))
    w, dw = kernel.w_dwdr(r, h)
    vol = dx ** dim
    nz = r > 0
    F = dw[nz] * r[nz] / (r[nz] ** 2 + (0.01 * h) ** 2)
    return {"moment": float(-np.sum(vol * r[nz] * dw[nz]) / dim),
            "g_full": float(np.sum(vol * np.abs(F))), "sigma0": float(vol * np.sum(w))}


@dataclass
class StepInfo:
    dt: float
    limit: str
    ksp_its: int


class Simulation:
    """Owned + ghost particles of this rank and everything a step needs."""

    def __init__(self, cfg: Config, comm, petsc_args: list, parts=None, dec=None,
                 progress=None):
        # progress(t, duration, steps): called on every rank at each tenth of the settling
        self.cfg, self.comm, self.progress = cfg, comm, progress
        sc = cfg.scene
        self.dim, self.dx = sc.dim, sc.dx
        self.kernel = get_kernel(sc.kernel, sc.dim)
        self.h = sc.h_factor * sc.dx
        self.rc = self.kernel.support * self.h
        self.skin = 0.1 * self.rc
        self.p_inf = AmbientPressure(cfg.ambient.p0, cfg.ambient.amplitude, cfg.ambient.period)
        self.liq = cfg.phases.get("liquid")
        self.gas = cfg.phases.get("gas")
        gas_kind = next((r.lattice for r in cfg.regions if r.phase == "gas"), "square")
        gas_kind = "staggered" if gas_kind == "rings" else gas_kind   # rings pack staggered
        self.lc_liq = lattice_constants(self.kernel, self.h, self.dx, self.dim, "square")
        self.lc_gas = lattice_constants(self.kernel, self.h, self.dx, self.dim, gas_kind)
        self.rho_kernel = None          # the gas's density kernel, when it is not the scene's
        if self.gas is not None and self.gas.density_kernel != "scene":
            k, h = density_kernel(self.gas.density_kernel, self.dim, self.rc)
            self.rho_kernel = (k, h, float(k.w(0.0, h)),
                               lattice_constants(k, h, self.dx, self.dim, gas_kind)["sigma0"])
        self.w0 = float(self.kernel.w(0.0, self.h))
        self.tables = None              # ghost-fluid boundary values (solver.boundary = "ghost")
        if cfg.solver.boundary == "ghost" and self.liq is not None:
            self.tables = boundary_tables(self.kernel, self.h, self.dx, self.dim)
        self.gravity = np.asarray(cfg.physics.gravity) if cfg.physics.gravity else None
        self.cfg_nu = [ph.nu for ph in cfg.phases.values()]   # no viscosity: no viscous pass
        st = cfg.surface_tension
        self.st = st if st is not None and st.sigma > 0 and self.liq and self.gas else None
        self.jump = None                # sigma kappa per particle, for the ``jump`` model
        if parts is None:
            parts, dec = distribute(build(cfg), comm, cfg)
        self.parts, self.dec = parts, dec
        for name, vec in (("ustar", True), ("row", False)):
            parts.add_field(name, np.float64 if vec else np.int64, vec)
        if self.tables is not None:     # the gas pressure the liquid sees (ghost boundary)
            parts.add_field("p_seen")
        if self.st is not None or cfg.shifting is not None or self.tables is not None:
            # scratch fields for the exchanges of surface tension, shifting and the bulk band
            parts.add_field("st_vec", np.float64, True)
            parts.add_field("st_scal", np.float64, False)
        self.tau = cfg.solver.relaxation_time
        fresh = "sigma_ref" not in parts.f      # a restart brings each particle's own reference
        if math.isfinite(self.tau):
            parts.add_field("sigma_ref")
        self.t, self.step_no, self.pattern = 0.0, 0, 0
        self.t_stop = math.inf          # the runner sets the next output time
        # wall seconds per part of the step, for the step benchmark and summary.json
        self.timers = dict.fromkeys(("neighbours", "ppe_assembly", "ppe_solve", "surface_tension",
                                     "shifting", "total"), 0.0)
        self.ppe = None
        if self.liq is not None:
            from .ppe import PPESolver
            self.ppe = PPESolver(comm, cfg.solver, petsc_args)
        self.rebuild()
        self.settling, self.settle_steps = False, 0
        start = not self.comm.allreduce(bool(np.any(parts.p[:parts.n_owned])))  # not a restart
        if start:
            if self.gas is not None and self.gas.calibrate_mass:
                self._calibrate_gas_mass()
            self._initial_pressure()
        if math.isfinite(self.tau) and fresh:
            n = parts.n_owned
            parts.f["sigma_ref"][:n] = liquid_number_density(self._geom(), self.w0)
        if start and cfg.time.settle > 0 and self.gas is not None:
            self.settle_steps = self.settle(cfg.time.settle)

    def _calibrate_gas_mass(self, sweeps: int = 200, tol: float = 1e-10) -> None:
        """Scale each gas particle's mass so that its summed density is the phase's ``rho``
        (``[phase.gas] calibrate_mass``): ``m_a <- m_a rho_0 / rho_a``, repeated until the
        largest deviation is below ``tol`` (or ``sweeps`` passes; collective).

        Why: the summation of a ring packing, or of a lattice-filled circle's staircase, is not
        the staggered lattice's whose sum divides it: uncalibrated, the rings at the interface
        and at the centre start off ``rho_0`` (a lattice-filled circle's corner rows by up to
        40% at R/dx = 5), so the bubble starts out of equilibrium and rings."""
        from mpi4py import MPI
        parts, n = self.parts, self.parts.n_owned
        gas = parts.phase[:n] == GAS
        g = self._geom()
        for _ in range(sweeps):
            rho = self._summed_gas_density(g, parts.m / parts.rho)[gas]
            dev = self.comm.allreduce(float(np.max(np.abs(rho / self.gas.rho - 1.0)))
                                      if rho.size else 0.0, op=MPI.MAX)
            if dev < tol:
                break
            parts.m[:n][gas] *= self.gas.rho / rho
            self.halo.update(parts, ["m"])

    def settle(self, duration: float) -> int:
        """Let the gas find its place against the liquid before ``t = 0`` (``[time] settle``).

        Steps at ``P_inf(0)`` with the liquid held where it is and the gas's velocity damped
        (``v <- v exp(-dt / tau)``, ``tau = duration / 8``); then the clock, the step count and
        all velocities go back to 0 (and the gas masses are calibrated again when the scene
        asks). Why: the two lattices meet with a gap that is not the gap the pair forces hold,
        so a lattice-filled bubble's gas rows move into it in the first acoustic times, the
        bubble pressure drops by ~1% (R/dx = 5-10) and the bubble rings. Returns the steps."""
        parts = self.parts
        self.settling, steps, t = True, 0, 0.0
        tau = duration / 8.0
        mark = 0.1 * duration
        while t < duration:
            if self.gas.calibrate_mass:     # the gas pressure held uniform while it settles
                self._calibrate_gas_mass(sweeps=2, tol=0.0)
            info = self.step()
            t += info.dt
            self.t = 0.0
            n = parts.n_owned
            gas = parts.phase[:n] == GAS
            parts.v[:n][gas] *= math.exp(-info.dt / tau)
            self.halo.update(parts, ["v"])      # the ghosts' copies too (viscosity reads them)
            steps += 1
            if self.progress is not None and t >= mark:
                self.progress(t, duration, steps)
                mark += 0.1 * duration
        self.settling = False
        parts.v[:] = 0.0
        self.step_no = 0
        if self.gas.calibrate_mass:
            self._calibrate_gas_mass()
        self._gas_pressure(self._geom())
        return steps

    def _initial_pressure(self) -> None:
        """Gas and wall pressure from the initial density; the liquid starts at ``P_inf(0)``
        (the first PPE solve replaces it; it is only the solver's initial guess)."""
        n = self.parts.n_owned
        self.parts.p[:n][self.parts.phase[:n] == LIQUID] = self.p_inf.scalar(0.0)
        self.halo.update(self.parts, ["p"])
        self._gas_pressure(self._geom())

    # ------------------------------------------------------------------ neighbours
    def rebuild(self) -> None:
        """Migrate, rebuild ghosts and the (skin-padded) pair list, renumber the PPE rows."""
        parts = self.parts
        migrate(parts, self.dec, self.comm)
        self.halo = build_halo(parts, self.dec, self.comm, self.rc + self.skin)
        pairs = build_pairs(parts.x, parts.n_owned, self.rc + self.skin)
        self.pi, self.pj = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
        n = parts.n_owned
        liq = parts.phase[:n] == LIQUID
        self.liq_rows = np.flatnonzero(liq)
        n_liq = len(self.liq_rows)
        self.row_start = self.comm.exscan(n_liq) or 0
        self.n_rows = self.comm.allreduce(n_liq)
        row = parts.f["row"]
        row[:] = -1
        row[self.liq_rows] = self.row_start + np.arange(n_liq)
        self.halo.update(parts, ["row"])
        self.pairs_liq = liq[self.pi]
        ph = parts.phase
        self.phi, self.phj = ph[self.pi], ph[self.pj]
        nus = {LIQUID: (self.liq.nu if self.liq else 0.0, (LIQUID,)),
               GAS: (self.gas.nu if self.gas else 0.0, (GAS, WALL))}
        self.nu_pair = pair_viscosity(self.phi, self.phj, nus)
        self.moment = np.where(ph[:n] == GAS, self.lc_gas["moment"], self.lc_liq["moment"])
        self.x_built = parts.x[:n].copy()
        self.pattern += 1

    def _needs_rebuild(self, bad: int) -> tuple:
        n = self.parts.n_owned
        d = self.parts.x[:n] - self.x_built
        disp = float(np.sqrt(np.max(np.sum(d * d, axis=1)))) if n else 0.0
        from mpi4py import MPI
        out = np.empty(2)
        self.comm.Allreduce(np.array([disp, float(bad)]), out, MPI.MAX)
        return out[0] > 0.5 * self.skin, out[1] > 0

    # ------------------------------------------------------------------ time step
    def time_step(self) -> tuple:
        """``dt`` from the acoustic (gas), advective, viscous and body-force limits, and which binds."""
        from mpi4py import MPI
        n = self.parts.n_owned
        moving = self.parts.phase[:n] != WALL
        v = self.parts.v[:n][moving]
        umax = float(np.sqrt(np.max(np.sum(v * v, axis=1)))) if len(v) else 0.0
        umax = self.comm.allreduce(umax, MPI.MAX)
        cfl, h = self.cfg.time.cfl, self.h
        lim = {"dt_max": self.cfg.time.dt_max}
        if self.gas is not None:
            lim["acoustic"] = cfl * h / (self.gas.c + umax)
        if umax > 0:
            lim["advective"] = cfl * h / umax
        nu = max([ph.nu for ph in (self.liq, self.gas) if ph is not None] + [0.0])
        if nu > 0:
            lim["viscous"] = 0.125 * h * h / nu
        if self.gravity is not None and np.any(self.gravity):
            lim["body force"] = cfl * math.sqrt(h / float(np.linalg.norm(self.gravity)))
        if self.st is not None:
            lim["capillary"] = capillary_dt(h, self.st.sigma, self.liq.rho, self.gas.rho)
        name = min(lim, key=lim.get)
        # land exactly on the next output (or end) time, unless that leaves a sliver
        gap = self.t_stop - self.t
        if 0 < gap <= 1.5 * lim[name]:
            return (gap if gap <= lim[name] else 0.5 * gap), name
        return lim[name], name

    # ------------------------------------------------------------------ the step
    def _geom(self) -> PairGeom:
        return make_geom(self.pi, self.pj, self.parts.x, self.kernel, self.h, self.parts.n_owned,
                         self.phi, self.phj)

    def _gas_pressure(self, g: PairGeom) -> None:
        """Gas density and pressure on owned gas, then wall pressure; both sent to the ghosts."""
        parts, n = self.parts, self.parts.n_owned
        ph = parts.phase
        if self.gas is not None:
            gas = ph[:n] == GAS
            vol = parts.m / parts.rho
            rho = self._summed_gas_density(g, vol)
            parts.rho[:n][gas] = rho[gas]
            parts.p[:n][gas] = isothermal_pressure(rho[gas], self.gas.c)
            self.halo.update(parts, ["rho", "p"])
            mode = self.cfg.solver.interface_row
            if self.tables is not None and mode != "seen":
                # the interface row (or band) takes the pressure of the gas behind it, in every use
                vol = parts.m / parts.rho
                p = interface_gas_pressure(g, vol, parts.p, self.dx)
                parts.p[:n][gas] = p[gas]
                self.halo.update(parts, ["p"])
            wall = ph[:n] == WALL
            if self.cfg.walls:      # a collective call: decided by the scene, not by this rank
                pw = wall_pressure(g, parts.p, self.p_inf.scalar(self.t))
                parts.p[:n][wall] = pw[wall]
                self.halo.update(parts, ["p"])

    def _summed_gas_density(self, g: PairGeom, vol: np.ndarray) -> np.ndarray:
        """:func:`gas_density` with the scene's kernel or the gas's own density kernel."""
        if self.rho_kernel is None:
            return gas_density(g, self.parts.m, vol, self.w0, self.lc_gas["sigma0"])
        k, h, w0, sigma0 = self.rho_kernel
        gp = g.phi == GAS                  # only the gas rows need it
        w = np.zeros_like(g.w)
        w[gp] = k.w(g.r[gp], h)
        return gas_density(g, self.parts.m, vol, w0, sigma0, w)

    def _boundary_values(self, g: PairGeom, vol: np.ndarray):
        """Ghost boundary data of this step (None with the penalty boundary): the gas pressures
        the liquid sees, sent to the ghosts, and the liquid rows' ghost weights."""
        if self.tables is None:
            return None
        parts, n = self.parts, self.parts.n_owned
        mode = self.cfg.solver.interface_row
        if self.gas is None or mode == "pressure":   # "pressure": p already holds the replacement
            parts.f["p_seen"][:n] = parts.p[:n]
        elif mode == "bulk":
            parts.f["p_seen"][:n] = bulk_gas_pressure(g, vol, parts.p, self._exchange)
        else:
            parts.f["p_seen"][:n] = interface_gas_pressure(g, vol, parts.p, self.dx)
        self.halo.update(parts, ["p_seen"])
        return liquid_boundary(g, vol, self.w0, self.lc_liq["sigma0"], self.lc_liq["g_full"],
                               self.tables, self.dx)

    def _liquid(self, g: PairGeom, dt: float, vol: np.ndarray, acc: np.ndarray, ghost) -> int:
        """Predictor, PPE solve; returns the KSP iterations."""
        parts, n = self.parts, self.parts.n_owned
        ph = parts.phase
        liq = ph[:n] == LIQUID
        ustar = parts.f["ustar"]
        ustar[:n] = parts.v[:n]
        ustar[:n][liq] += dt * acc[liq]
        self.halo.update(parts, ["ustar"])
        p_inf = self.p_inf.scalar(self.t + dt)
        t0 = time.perf_counter()
        # the liquid sees the gas's pressure less the capillary jump (``jump`` model)
        p_known = self._p_seen()
        if self.jump is not None:
            p_known = p_known - np.where(parts.phase == GAS, self.jump, 0.0)
        indptr, cols, vals, rhs = assemble_rows(
            g, parts.f["row"], vol, ustar, p_known, self.liq.rho, self.lc_liq["g_full"],
            p_inf, dt, self.liq_rows, self.pairs_liq, self._target_div(g), ghost)
        x0 = parts.p[:n][liq]
        t1 = time.perf_counter()
        p, its = self.ppe.solve(self.row_start, self.n_rows, indptr, cols, vals, rhs, x0,
                                self.pattern, self.step_no)
        t2 = time.perf_counter()
        self.timers["ppe_assembly"] += t1 - t0
        self.timers["ppe_solve"] += t2 - t1
        parts.p[:n][liq] = p
        self.halo.update(parts, ["p"])
        return its

    def _p_seen(self) -> np.ndarray:
        """Pressures as the liquid sees them: the interface gas row's replaced (ghost mode)."""
        return self.parts.p if self.tables is None else self.parts.f["p_seen"]

    def _exchange(self, owned: np.ndarray) -> np.ndarray:
        """Owned-row values -> owned + ghost rows, through the halo (scratch fields; the
        surface-tension, shifting and bulk-band passes)."""
        name = "st_vec" if owned.ndim == 2 else "st_scal"
        arr = self.parts.f[name]
        arr[: self.parts.n_owned] = owned
        self.halo.update(self.parts, [name])
        return arr.copy()

    def _surface_tension(self, g: PairGeom, vol: np.ndarray) -> np.ndarray:
        """Surface-tension acceleration of every owned particle (walls 0): the scene's model,
        ``csf`` (the paper's, Morris 2000) or ``adami`` (Adami, Hu & Adams 2010) as a body
        force; ``jump`` as the Young–Laplace jump ``p_gas - p_liquid = sigma kappa`` in the
        values each phase sees of the other (``self.jump``), and no body force."""
        model = adami_accel if self.st.model == "adami" else csf_accel
        acc, _, kappa = model(g, self.parts.phase, vol, self.parts.rho, self.st.sigma, self.h,
                              self.lc_liq["moment"], exchange=self._exchange, w0=self.w0,
                              smooth=self.st.smoothing, return_parts=True)
        if self.st.model != "jump":
            return acc
        if self.tables is not None:     # ghost values put the jump at the interface itself
            n = self.parts.n_owned
            d = interface_distance(g, vol, self.w0, self.tables, self.dx)
            kappa = curvature_at_interface(kappa, d, self.parts.phase[:n] == GAS, self.dim)
            near = (d < self.dx) & (self.parts.phase[:n] == GAS)   # the gas row at the interface
            both = self._exchange(np.stack([kappa * near, near.astype(float)]
                                           + [np.zeros(n)] * (self.dim - 2), axis=1))
            kappa = interface_average(g, both[:, 0], both[:, 1], self.w0)
        self.jump = self._exchange(self.st.sigma * kappa)
        return np.zeros_like(acc)

    def _target_div(self, g: PairGeom):
        """The liquid rows' number-density relaxation (None when the scene has it off)."""
        if not math.isfinite(self.tau):
            return None
        rows = self.liq_rows
        sigma = liquid_number_density(g, self.w0)[rows]
        return density_relaxation(sigma, self.parts.f["sigma_ref"][rows], self.tau)

    def step(self) -> StepInfo:
        """Advance one time step."""
        t_start = time.perf_counter()
        parts = self.parts
        dt, limit = self.time_step()
        if dt < self.cfg.time.dt_min:
            raise UnstableRun(f"time step {dt:.3g} below the floor {self.cfg.time.dt_min:g} "
                              f"({limit} limit) at step {self.step_no}, t = {self.t:.6g}")
        g = self._geom()
        t_geom = time.perf_counter() - t_start
        self._gas_pressure(g)
        vol = parts.m / parts.rho       # after the gas density: one set of volumes per step
        n = parts.n_owned
        ph = parts.phase
        # non-pressure forces, from u^n, for the gas and the liquid's predictor alike
        acc = np.zeros((n, self.dim))
        if np.any(self.cfg_nu):
            acc += viscous_accel(g, parts.v, vol, self.nu_pair, self.moment)
        if self.gravity is not None:
            acc += self.gravity
        if self.st is not None:
            t_st = time.perf_counter()
            acc += self._surface_tension(g, vol)
            self.timers["surface_tension"] += time.perf_counter() - t_st
        ghost = self._boundary_values(g, vol)
        its = self._liquid(g, dt, vol, acc, ghost) if self.liq is not None else 0
        a = pressure_accel(g, parts.p, parts.rho, vol, self.p_inf.scalar(self.t + dt),
                           self.moment, self.jump, ghost, self._p_seen())
        gas = ph[:n] == GAS
        parts.v[:n][gas] += dt * (a[gas] + acc[gas])
        liq = ph[:n] == LIQUID
        if not self.settling:
            parts.v[:n][liq] = parts.f["ustar"][:n][liq] + dt * a[liq]
        moving = (ph[:n] != WALL) & ~(liq & self.settling)
        parts.x[:n][moving] += dt * parts.v[:n][moving]
        self._shift(g, vol)
        self.t += dt
        self.step_no += 1
        t_nb = time.perf_counter()
        self._after_step()
        self.timers["neighbours"] += t_geom + time.perf_counter() - t_nb
        self.timers["total"] += time.perf_counter() - t_start
        return StepInfo(dt, limit, its)

    def _shift(self, g: PairGeom, vol: np.ndarray) -> None:
        """Particle shifting of the liquid, when the scene has ``[shifting]`` and it is due."""
        sh = self.cfg.shifting
        if sh is None or self.liq is None or self.settling or self.step_no % sh.interval != 0:
            return
        t_sh = time.perf_counter()
        n = self.parts.n_owned
        # from x^n's geometry: a diffusion of the liquid's disorder, tangential at boundaries
        self.parts.x[:n] += shift_displacement(
            g, vol, self.parts.phase, self.h, self.dx, self.lc_liq["sigma0"], self.w0,
            coeff=sh.coeff, max_frac=sh.max_frac, exchange=self._exchange)
        self.timers["shifting"] += time.perf_counter() - t_sh

    def timing(self) -> dict:
        """Seconds spent so far in each part of the step (this rank), ``rest`` included."""
        tm = dict(self.timers)
        tm["rest"] = tm["total"] - sum(tm[k] for k in tm if k != "total")
        return tm

    def _after_step(self) -> None:
        """Instability checks (collective) and the neighbour refresh for the next step."""
        parts, n = self.parts, self.parts.n_owned
        problem = self._local_problem()
        rebuild, bad = self._needs_rebuild(1 if problem else 0)
        if bad:
            msgs = [m for m in self.comm.allgather(problem) if m]
            raise UnstableRun(msgs[0])
        if rebuild:
            self.rebuild()
        else:
            self.halo.update(parts, ["x", "v"])

    def _local_problem(self) -> str:
        """A message naming the first non-finite value or escaped particle on this rank, or ''."""
        parts, n = self.parts, self.parts.n_owned
        bad = ~(np.all(np.isfinite(parts.v[:n]), axis=1) & np.isfinite(parts.p[:n]))
        lo, hi = np.asarray(self.cfg.domain.lower), np.asarray(self.cfg.domain.upper)
        per = np.asarray(self.cfg.domain.periodic)
        out = np.any(((parts.x[:n] < lo) | (parts.x[:n] > hi)) & ~per, axis=1)
        for mask, what in ((bad, "non-finite velocity or pressure"),
                           (out, "a particle left the domain")):
            if np.any(mask):
                k = int(np.flatnonzero(mask)[0])
                return (f"run became unstable at step {self.step_no}, t = {self.t:.6g}: {what} "
                        f"(rank {self.comm.rank}, particle id {int(parts.gid[k])}, "
                        f"x = {np.array2string(parts.x[k], precision=4)})")
        return ""
