"""The CI-SPH time step: a fixed pipeline over the scene's models, and its time-step control.

Data flows one way through a step (docs/method.md, "Where each part of a step lives")::

    geometry of the pairs (Verlet list, rebuilt when a particle moved half the skin)
    -> state     (gas law eq. 5, interface row, wall pressure)          models' ``state``
    -> explicit accelerations from u^n (viscosity, gravity, CSF)          models' ``accel``
    -> boundary values (what the liquid sees of the gas, the jump,
       the ghost weights)                                                  models' ``boundary``
    -> projection: u*, the PPE (eqs. 3-4) with the relaxation target      models' ``target``
    -> pressure accelerations (eq. 1 gas, eq. 6 liquid) -> u^{n+1}, x^{n+1}
    -> after the update (shifting)                                        models' ``after``
    -> k - 1 gas sub-steps to the end of the liquid's step k dt (multi-rate,
       ``time.substeps``): the gas's state and forces again, the liquid
       moving on                                           models marked ``substep``

Which models a scene has comes from the table of phase pairs and its sections
(:func:`cisph_par.physics.phases.build_models`); a model a scene does not use is not built,
and a hook a model does not have is not called. The neighbour list is built with a skin
(``rc + skin``) and kept while every particle has moved less than half the skin; in between,
only positions and the fields a step needs travel to the ghosts. Kernel values beyond ``rc``
are zero, so the padded list gives the same sums.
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
from .physics.ambient import ambient_from_config
from .physics.boundary import boundary_tables
from .physics.model import HOOKS, StepState, overrides
from .physics.phases import build_models, check_pairs, divergence_time
from .physics.ppe_rows import (assemble_rows, divergence_correction, divergence_memory,
                                memory_rows, wall_neighbour_rows)
from .physics.pressure import pressure_accel
from .scene import build, lattice_constants  # noqa: F401 (lattice_constants: public here too)

HALO_FIELDS = ("x", "v", "m", "rho", "p", "phase", "gid")
# the limits that bind the gas's step alone: with multi-rate stepping the liquid steps the
# smallest of the others, the gas sub-steps within it
GAS_LIMITS = ("acoustic", "gas viscous")


@dataclass
class StepInfo:
    dt: float
    limit: str
    ksp_its: int
    substeps: int = 1       # the gas's sub-steps in this liquid step (multi-rate)


class SettleStopped(Exception):
    """A stop signal arrived while the gas settled before t = 0 (there is no checkpoint yet)."""

    def __init__(self, t: float, duration: float):
        super().__init__(f"{t:.4g} of {duration:g}")
        self.t, self.duration = t, duration


class Simulation:
    """Owned + ghost particles of this rank, the scene's models, and the step over them."""

    def __init__(self, cfg: Config, comm, petsc_args: list, parts=None, dec=None,
                 progress=None, settle_now: bool = True):
        # progress(t, duration, steps): called on every rank at each tenth of the settling
        self.cfg, self.comm, self.progress = cfg, comm, progress
        sc = cfg.scene
        self.dim, self.dx = sc.dim, sc.dx
        self.kernel = get_kernel(sc.kernel, sc.dim)
        self.h = sc.h_factor * sc.dx
        self.rc = self.kernel.support * self.h
        self.skin = 0.1 * self.rc
        self.w0 = float(self.kernel.w(0.0, self.h))
        self.p_inf = ambient_from_config(cfg.ambient)
        # the uniform body force every phase feels (gravity), or None
        self.body_force = (np.asarray(cfg.physics.gravity, float)
                           if cfg.physics.gravity is not None else None)
        self.liq = cfg.phases.get("liquid")
        gas_kind = next((r.lattice for r in cfg.regions if r.phase == "gas"), "staggered")
        self.gas_lattice = "staggered" if gas_kind == "rings" else gas_kind  # rings pack so
        self.lc_liq = lattice_constants(self.kernel, self.h, self.dx, self.dim, "square")
        self.lc_gas = lattice_constants(self.kernel, self.h, self.dx, self.dim, self.gas_lattice)
        # the liquid's flat-boundary tables (ghost boundary values), shared by its models
        self.tables = (boundary_tables(self.kernel, self.h, self.dx, self.dim)
                       if cfg.solver.boundary == "ghost" and self.liq is not None else None)
        self.models = build_models(cfg)
        self.tau_d = divergence_time(cfg)
        self.hooks = {k: [m for m in self.models if overrides(m, k)] for k in HOOKS}
        self.sub_hooks = {k: [m for m in self.hooks[k] if m.substep] for k in ("state", "accel")}
        self._sub_pattern, self._sub_pairs, self.substeps_done = -1, None, 0
        self.gas_law = next((m for m in self.models if m.name == "gas law"), None)
        # walls are unknowns of the liquid's PPE (physics/walls.py, LiquidWall)
        self.liquid_wall = any(m.name == "liquid wall" for m in self.models)
        self.wall_rows = np.zeros(0, np.int64)
        self.wet = False            # some wall touches the liquid (set at every rebuild)
        if parts is None:
            parts, dec = distribute(build(cfg), comm, cfg)
        self.parts, self.dec = parts, dec
        # a model whose fields a restart brings keeps them; the others start afresh
        fresh = [m for m in self.models if not any(f[0] in parts.f for f in m.fields)]
        for name, vec in (("ustar", True), ("row", False)):
            parts.add_field(name, np.float64 if vec else np.int64, vec)
        # scratch fields of :meth:`exchange` (surface tension, shifting, the bulk band)
        parts.add_field("st_vec", np.float64, True)
        parts.add_field("st_scal", np.float64, False)
        if cfg.time.substeps > 1:     # what the gas's sub-steps hold from the liquid's step
            parts.add_field("acc_held", np.float64, True)
            parts.add_field("jump_held", np.float64, False)
        for m in self.models:
            for name, dtype, vec in m.fields:
                if name not in parts.f:     # a restart brings a model's own fields
                    parts.add_field(name, dtype, vec)
            m.setup(self)
        self.t, self.step_no, self.pattern = 0.0, 0, 0
        self.t_stop = math.inf          # the runner sets the next output time
        # wall seconds per part of the step, for the step benchmark and summary.json
        self.timers = dict.fromkeys(("neighbours", "ppe_assembly", "ppe_solve", "surface_tension",
                                     "shifting", "gas_substeps", "total"), 0.0)
        self.ppe = None
        if self.liq is not None:
            from .ppe import PPESolver
            self.ppe = PPESolver(comm, cfg.solver, petsc_args)
        self.rebuild()
        self.settling, self.settle_steps = False, 0
        self.settle_pending = False     # a settling left for the caller (settle_now=False)
        self._start(fresh, settle_now)

    def _start(self, fresh: list, settle_now: bool = True) -> None:
        """A fresh run: the gas masses calibrated, the initial pressure, the models' own start,
        then the settling. A restart (its pressures are not all zero) keeps its state."""
        start = not self.comm.allreduce(bool(np.any(self.parts.p[:self.parts.n_owned])))
        if start:
            if self.gas_law is not None and self.gas_law.calibrate:
                self.gas_law.calibrate_mass(self)
            self._initial_pressure()
        for m in self.hooks["start"]:
            if m in fresh:
                m.start(self)
        if start and self.cfg.time.settle > 0 and self.gas_law is not None:
            if settle_now:
                self.settle_steps = self.settle(self.cfg.time.settle)
            else:
                self.settle_pending = True

    def settle(self, duration: float, stop=None) -> int:
        """Let the gas find its place against the liquid before ``t = 0`` (``[time] settle``).

        Steps at ``P_inf(0)`` with the liquid held where it is and the gas's velocity damped
        (``v <- v exp(-dt / tau)``, ``tau = duration / 8``); then the clock, the step count and
        all velocities go back to 0 (and the gas masses are calibrated again when the scene
        asks). Why: the two lattices meet with a gap that is not the gap the pair forces hold,
        so without settling the gas rows move into it in the first acoustic times, the bubble
        pressure drops and the bubble rings (docs/validation.md, "The circular bubble: starting
        in equilibrium"). Returns the steps.

        ``stop`` (optional, a callable): asked after every step on every rank; when any rank
        says True the settling ends with :class:`SettleStopped` (collective)."""
        parts, law = self.parts, self.gas_law
        self.settling, steps, t = True, 0, 0.0
        tau = duration / 8.0
        mark = 0.1 * duration
        # The ambient held at P_inf(0) while the clock stands at 0: a step reads P_inf(t + dt),
        # which for [ambient] form = "step" at t_step = 0 is already the new level.
        self.p_inf, forcing = self.p_inf.constant_at(0.0), self.p_inf
        try:
            while t < duration:
                if law.calibrate:     # the gas pressure held uniform while it settles
                    law.calibrate_mass(self, sweeps=2, tol=0.0)
                info = self.step()
                t += info.dt
                self.t = 0.0
                n = parts.n_owned
                gas = parts.phase[:n] == GAS
                parts.v[:n][gas] *= math.exp(-info.dt / tau)
                self.halo.update(parts, ["v"])      # the ghosts' copies too (viscosity reads them)
                steps += 1
                if stop is not None and self._any(bool(stop())):
                    raise SettleStopped(t, duration)
                if self.progress is not None and t >= mark:
                    self.progress(t, duration, steps)
                    mark += 0.1 * duration
        finally:
            self.p_inf = forcing
        self.settling = False
        parts.v[:] = 0.0
        self.step_no = 0
        if law.calibrate:
            law.calibrate_mass(self)
        self._state(StepState(self.geom(), 0.0, self.t))
        return steps

    def _any(self, flag: bool) -> bool:
        from mpi4py import MPI
        return bool(self.comm.allreduce(flag, op=MPI.LOR))

    def _initial_pressure(self) -> None:
        """Gas and wall pressure from the initial density; the liquid starts at ``P_inf(0)``
        (the first PPE solve replaces it; it is only the solver's initial guess)."""
        n = self.parts.n_owned
        self.parts.p[:n][self.parts.phase[:n] == LIQUID] = self.p_inf.scalar(0.0)
        self.halo.update(self.parts, ["p"])
        self._state(StepState(self.geom(), 0.0, self.t))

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
        ph = parts.phase
        self.phi, self.phj = ph[self.pi], ph[self.pj]
        self._static = {}           # the pair list's masks and subsets (physics.make_geom)
        if self.liquid_wall:        # the walls with liquid in (padded) reach are unknowns too
            wet = np.zeros(n, bool)
            wet[self.pi[(self.phi == WALL) & (self.phj == LIQUID)]] = True
            self.wall_rows = np.flatnonzero(wet)
        self.wet = self.comm.allreduce(len(self.wall_rows)) > 0
        n_unk = len(self.liq_rows) + len(self.wall_rows)
        self.row_start = self.comm.exscan(n_unk) or 0
        self.n_rows = self.comm.allreduce(n_unk)
        row = parts.f["row"]
        row[:] = -1
        row[self.liq_rows] = self.row_start + np.arange(len(self.liq_rows))
        row[self.wall_rows] = self.row_start + len(self.liq_rows) + np.arange(len(self.wall_rows))
        self.halo.update(parts, ["row"])
        self._check_pairs()
        self.moment = np.where(ph[:n] == GAS, self.lc_gas["moment"], self.lc_liq["moment"])
        self.x_built = parts.x[:n].copy()
        self.pattern += 1
        for m in self.hooks["rebuild"]:
            m.rebuild(self)

    def _check_pairs(self) -> None:
        """Every pair of phases within the kernel's reach has a treatment (collective)."""
        d = self.parts.x[self.pi] - self.parts.x[self.pj]
        near = np.einsum("pk,pk->p", d, d) < self.rc * self.rc
        msg = ""
        try:
            check_pairs(self.phi[near], self.phj[near])
        except Exception as exc:        # InputError: the same verdict on every rank
            msg = str(exc)
        msgs = [m for m in self.comm.allgather(msg) if m]
        if msgs:
            from .errors import InputError
            raise InputError(msgs[0])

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
        """``(dt, limit, k)``: ``dt`` from the models' limits (acoustic, viscous, body force,
        capillary), the advective limit and ``dt_max``, the name of the one that binds, and
        the gas sub-steps ``k`` per liquid step (multi-rate, ``time.substeps``): when a gas
        limit binds (:data:`GAS_LIMITS`), the liquid steps ``k dt``, ``k`` the most whole
        gas steps within the liquid's own limits. The step lands exactly on the next output (or end)
        time, unless that leaves a sliver."""
        from mpi4py import MPI
        n = self.parts.n_owned
        v = self.parts.v[:n]      # moving walls count: the liquid's speed relative to them
        umax = float(np.sqrt(np.max(np.sum(v * v, axis=1)))) if len(v) else 0.0
        umax = self.comm.allreduce(umax, MPI.MAX)
        lim = {"dt_max": self.cfg.time.dt_max}
        if umax > 0:
            lim["advective"] = self.cfg.time.cfl * self.h / umax
        for m in self.models:      # two models may name the same limit: the tighter holds
            for key, value in m.dt_limits(self, umax).items():
                lim[key] = min(value, lim.get(key, math.inf))
        name = min(lim, key=lim.get)
        dt, k = lim[name], 1
        kmax = self.cfg.time.substeps
        if kmax > 1 and name in GAS_LIMITS and not self.settling and self.liq is not None:
            liquid = min(val for key, val in lim.items() if key not in GAS_LIMITS)
            k = int(min(kmax, math.floor(liquid / dt * (1 + 1e-12))))
        gap = self.t_stop - self.t
        if 0 < gap <= 1.5 * k * dt:
            whole = gap if gap <= k * dt else 0.5 * gap
            k = max(1, math.ceil(whole / dt * (1 - 1e-12)))
            dt = whole / k
        return dt, name, k

    # ------------------------------------------------------------------ the step
    def geom(self) -> PairGeom:
        """The pair geometry of the present positions over the current pair list."""
        return make_geom(self.pi, self.pj, self.parts.x, self.kernel, self.h, self.parts.n_owned,
                         self.phi, self.phj, self._static)

    _geom = geom            # the name the diagnostics and older scripts use

    def exchange(self, owned: np.ndarray) -> np.ndarray:
        """Owned-row values -> owned + ghost rows, through the halo (scratch fields; the
        surface-tension, shifting and bulk-band passes). Collective."""
        name = "st_vec" if owned.ndim == 2 else "st_scal"
        arr = self.parts.f[name]
        arr[: self.parts.n_owned] = owned
        self.halo.update(self.parts, [name])
        return arr.copy()

    def _run(self, hook: str, st: StepState) -> None:
        """Every model's ``hook``, in order, each followed by the halo refresh it asks for."""
        for m in self.hooks[hook]:
            getattr(m, hook)(self, st)
            if hook in m.sends:
                self.halo.update(self.parts, list(m.sends[hook]))

    def _state(self, st: StepState) -> None:
        self._run("state", st)

    def _project(self, st: StepState, acc: np.ndarray) -> int:
        """The liquid's projection: ``u* = u^n + dt a``, the PPE for the owned liquid rows
        (gas and walls as known values, through what the boundary models let the liquid see),
        solved into ``p``; returns the KSP iterations."""
        parts, n, dt = self.parts, self.parts.n_owned, st.dt
        liq = parts.phase[:n] == LIQUID
        ustar = parts.f["ustar"]
        ustar[:n] = parts.v[:n]
        ustar[:n][liq] += dt * acc[liq]
        self.halo.update(parts, ["ustar"])
        t0 = time.perf_counter()
        p_known = st.p_seen
        if st.jump is not None:         # the liquid sees the gas less the capillary jump
            p_known = p_known - np.where(parts.phase == GAS, st.jump, 0.0)
        target, memory, corrected = self._source_terms(st)
        csr = assemble_rows(
            st.g, parts.f["row"], st.vol if st.vol_liq is None else st.vol_liq, ustar, p_known,
            self.liq.rho, self.lc_liq["g_full"],
            self.p_inf.scalar(st.t + dt), dt, self.liq_rows, None, target, st.ghost,
            wall_unknown=self.liquid_wall, memory=memory, corrected=corrected)
        x0 = parts.p[:n][liq]
        for m in self.hooks["wall"]:
            m.wall(self, st)
        if st.wall_rows is not None:
            csr = _stack_csr(csr, st.wall_rows)
            x0 = np.concatenate([x0, parts.f["p_wl"][self.wall_rows]])
        t1 = time.perf_counter()
        p, its = self.ppe.solve(self.row_start, self.n_rows, *csr, x0, self.pattern,
                                self.step_no)
        self.timers["ppe_assembly"] += t1 - t0
        self.timers["ppe_solve"] += time.perf_counter() - t1
        self._set_pressure(p, st)
        return its

    def _source_terms(self, st: StepState) -> tuple:
        """What the PPE's source takes besides ``div(u*)``: the relaxation's target, the
        projection's memory ``(u^n, beta per row)`` and the divergence's correction matrices
        (each None when the scene does not use it)."""
        target = None
        for m in self.hooks["target"]:
            target = m.target(self, st)
        beta = divergence_memory(st.dt, self.tau_d)
        memory = ((self.parts.v, memory_rows(st.g, None, self.liq_rows, beta))
                  if beta > 0.0 else None)
        corrected = None
        if self.cfg.solver.divergence == "corrected":
            # rows next to a wall keep the plain sum, which pairs with the wall's rows
            skip = (wall_neighbour_rows(st.g, None, self.liq_rows)
                    if self.liquid_wall else None)
            vol = st.vol if st.vol_liq is None else st.vol_liq
            corrected = divergence_correction(st.g, vol, None, self.liq_rows,
                                              self.lc_liq["moment"], skip)
        return target, memory, corrected

    def _set_pressure(self, p: np.ndarray, st: StepState) -> None:
        """The PPE's solution into the owned liquid (and wall) rows, then to the ghosts."""
        parts, n = self.parts, self.parts.n_owned
        liq = parts.phase[:n] == LIQUID
        n_liq = len(self.liq_rows)
        parts.p[:n][liq] = p[:n_liq]
        if st.wall_rows is not None:
            parts.f["p_wl"][self.wall_rows] = p[n_liq:]
            self.halo.update(parts, ["p", "p_wl"])
        else:
            self.halo.update(parts, ["p"])

    def _pressure_accel(self, st: StepState) -> np.ndarray:
        """``-grad p / rho`` of every owned particle at this step's pressures (eq. 6)."""
        parts = self.parts
        return pressure_accel(st.g, parts.p, parts.rho, st.vol, self.p_inf.scalar(st.t + st.dt),
                              self.moment, st.jump, st.ghost, st.p_seen,
                              parts.f["p_wl"] if self.liquid_wall else None, st.vol_liq)

    def step(self) -> StepInfo:
        """Advance one liquid step through the pipeline (module docstring); with ``k > 1`` gas
        sub-steps (:meth:`time_step`), the gas's first sub-step is this one's and the other
        ``k - 1`` follow (:meth:`_substeps`)."""
        t_start = time.perf_counter()
        parts = self.parts
        dt, limit, k = self.time_step()
        if dt < self.cfg.time.dt_min:
            raise UnstableRun(f"time step {dt:.3g} below the floor {self.cfg.time.dt_min:g} "
                              f"({limit} limit) at step {self.step_no}, t = {self.t:.6g}")
        st = StepState(self.geom(), k * dt, self.t)
        t_geom = time.perf_counter() - t_start
        self._state(st)
        st.vol = parts.m / parts.rho     # after the gas density: one set of volumes per step
        st.p_seen = parts.p
        n = parts.n_owned
        ph = parts.phase
        acc = np.zeros((n, self.dim))   # non-pressure forces from u^n, gas and liquid alike
        for m in self.hooks["accel"]:
            a_m = m.accel(self, st)
            acc += a_m
            if k > 1 and not m.substep:         # held through the gas's sub-steps
                parts.f["acc_held"][:n] += a_m
        self._run("boundary", st)
        if k > 1 and st.jump is not None:   # held through the sub-steps, in a field that a
            parts.f["jump_held"][:] = st.jump  # rebuild carries
        its = self._project(st, acc) if self.liq is not None else 0
        a = self._pressure_accel(st)
        gas = ph[:n] == GAS
        parts.v[:n][gas] += dt * (a[gas] + acc[gas])
        liq = ph[:n] == LIQUID
        if not self.settling:
            parts.v[:n][liq] = parts.f["ustar"][:n][liq] + st.dt * a[liq]
        # walls move at their prescribed velocity (0 for a fixed wall); nothing moves but the
        # gas while it settles
        moving = ~((liq | (ph[:n] == WALL)) & self.settling)
        parts.x[:n][moving] += dt * parts.v[:n][moving]
        for m in self.hooks["after"]:
            m.after(self, st)
        self.t += dt
        self.step_no += 1
        t_nb = time.perf_counter()
        self._after_step()
        self.timers["neighbours"] += t_geom + time.perf_counter() - t_nb
        if k > 1:
            t_sub = time.perf_counter()
            self._substeps(dt, k - 1, st.jump is not None)
            self.timers["gas_substeps"] += time.perf_counter() - t_sub
        self.timers["total"] += time.perf_counter() - t_start
        return StepInfo(k * dt, limit, its, k)

    def _substeps(self, dt: float, count: int, jump: bool) -> None:
        """``count`` gas sub-steps of ``dt`` after a liquid step (multi-rate stepping).

        The liquid moves on at its new velocity and is, to the gas, a wall moving with it
        (:meth:`_liquid_seen_by_gas`); the gas steps as in :meth:`step`, over the pairs of its
        own and the walls' rows and the liquid rows next to it, with the models marked
        ``substep`` (its law, the interface row, the walls it sees, viscosity, gravity)
        evaluated again, the others' accelerations (surface tension) and the capillary jump
        (``jump``: the scene has one) held from the liquid's step. Why: the liquid's limits
        allow steps 10-30 times the gas's acoustic one, and the PPE is most of a step's cost;
        at a density ratio of 10 or more the liquid barely moves during the gas's acoustic
        time (docs/method.md, "Time step")."""
        parts = self.parts
        for _ in range(count):
            n = parts.n_owned
            if self._sub_pattern != self.pattern:       # the pair list was rebuilt
                self._sub_pattern = self.pattern
                sel = np.flatnonzero((self.phi != LIQUID) | (self.phj == GAS))
                self._sub_pairs = (sel, self.pi[sel], self.pj[sel], self.phi[sel], self.phj[sel],
                                   {})
                if jump:
                    self.halo.update(parts, ["jump_held"])
            sel, pi, pj, phi, phj, static = self._sub_pairs
            g = make_geom(pi, pj, parts.x, self.kernel, self.h, n, phi, phj, static)
            g.sub = sel
            st = StepState(g, dt, self.t)
            for m in self.sub_hooks["state"]:
                m.state(self, st)
                if "state" in m.sends:
                    self.halo.update(parts, list(m.sends["state"]))
            vol = parts.m / parts.rho
            st.vol = vol
            acc = parts.f["acc_held"][:n].copy()
            for m in self.sub_hooks["accel"]:
                acc += m.accel(self, st)
            a = pressure_accel(g, self._liquid_seen_by_gas(g, jump), parts.rho, vol,
                               self.p_inf.scalar(self.t + dt), self.moment,
                               parts.f["jump_held"] if jump else None)
            gas = parts.phase[:n] == GAS
            parts.v[:n][gas] += dt * (a[gas] + acc[gas])
            parts.x[:n] += dt * parts.v[:n]
            self.t += dt
            self.substeps_done += 1
            self._after_step()
        parts.f["acc_held"][:] = 0.0

    def _liquid_seen_by_gas(self, g, jump: bool) -> np.ndarray:
        """The pressures the gas sees in a sub-step (owned + ghost rows): its own, the walls',
        and for each liquid row next to the gas the Shepard average of that row's gas
        neighbours (:func:`~.physics.walls.wall_pressure`, carried along the hydrostatic
        gradient under gravity), less the held capillary jump that the gas adds back (``jump``:
        the scene has one). So the liquid is, to the gas, a wall moving with the liquid.

        Why: held as solved, the liquid is a fixed pressure to the gas, and the circular bubble
        at 1000:1 went unstable from its first maximum radius. Following the solve by the gas's
        change does not work either: the next solve moves the liquid's pressure next to the gas
        by much more than the gas's change, and each liquid step's jump pumped the inviscid
        gas's noise (the planar bubble at ``k = 8``: ``e_R`` 0.30; docs/validation.md, section
        13.9)."""
        from .physics.walls import wall_pressure
        parts, n = self.parts, self.parts.n_owned
        near = np.zeros(n, bool)
        near[g.i[g.pairs(LIQUID, GAS) & (g.w > 0)]] = True
        p = parts.p[:n].copy()
        p[near] = wall_pressure(g, parts.p, 0.0, parts.rho, self.body_force, LIQUID)[near]
        if jump:
            p[near] -= parts.f["jump_held"][:n][near]
        return self.exchange(p)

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
        lo, hi = np.asarray(self.cfg.domain.lower), np.asarray(self.cfg.domain.upper)
        per = np.asarray(self.cfg.domain.periodic)
        x = parts.x[:n]
        # the common case in a few whole-array reductions (every step and gas sub-step)
        if n == 0 or (math.isfinite(float(parts.v[:n].sum()) + float(parts.p[:n].sum()))
                      and np.all(per | ((x.min(axis=0) >= lo) & (x.max(axis=0) <= hi)))):
            return ""
        bad = ~(np.all(np.isfinite(parts.v[:n]), axis=1) & np.isfinite(parts.p[:n]))
        out = np.any(((parts.x[:n] < lo) | (parts.x[:n] > hi)) & ~per, axis=1)
        for mask, what in ((bad, "non-finite velocity or pressure"),
                           (out, "a particle left the domain")):
            if np.any(mask):
                k = int(np.flatnonzero(mask)[0])
                return (f"run became unstable at step {self.step_no}, t = {self.t:.6g}: {what} "
                        f"(rank {self.comm.rank}, particle id {int(parts.gid[k])}, "
                        f"x = {np.array2string(parts.x[k], precision=4)})")
        return ""


def _stack_csr(a: tuple, b: tuple) -> tuple:
    """Two local CSR blocks ``(indptr, cols, vals, rhs)``, ``b``'s rows after ``a``'s."""
    return (np.concatenate([a[0], b[0][1:] + a[0][-1]]), np.concatenate([a[1], b[1]]),
            np.concatenate([a[2], b[2]]), np.concatenate([a[3], b[3]]))
