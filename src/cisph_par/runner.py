"""``run``: the time loop around :class:`~cisph_par.integrator.Simulation`.

Writes into the run directory: ``scene.toml`` (the scene exactly as run, overrides applied),
``series.csv`` (one row per output time), ``fields.h5`` + ``fields.xdmf``, ``checkpoint.h5``
and ``summary.json`` (with the errors against the scene's reference). Only rank 0 prints.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np

from .config import Config, dumps
from .diagnostics import measure
from .errors import InputError

SERIES_COLUMNS = ["t", "R", "P_B", "P_inf", "step", "dt", "ksp_its", "kinetic_energy",
                  "gas_volume", "liquid_volume_drift", "mixing", "gas_umax", "wall_time"]


class _Stop:
    """SIGTERM/SIGINT set a flag; the loop checkpoints and exits cleanly at the next step."""

    def __init__(self):
        self.flag = False
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self.flag = True


def _prepare_dir(cfg: Config, out: Path, comm, restart: bool) -> None:
    if comm.rank == 0:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out {out}: cannot create the run directory ({exc.strerror})")
        tmp = out / "scene.toml.tmp"
        tmp.write_text(dumps(cfg.raw))
        os.replace(tmp, out / "scene.toml")
    comm.barrier()


class Loop:
    """State of the loop that the output and the summary need."""

    def __init__(self, cfg: Config, sim, out: Path, comm, quiet: bool):
        from .io import FieldWriter, SeriesWriter
        self.cfg, self.sim, self.out, self.comm, self.quiet = cfg, sim, out, comm, quiet
        append = sim.t > 0
        self.series = SeriesWriter(comm, str(out / "series.csv"), SERIES_COLUMNS, append=append,
                                   # keep the row at the checkpoint's own time: it is not redone
                                   t_restart=sim.t * (1 + 1e-12) + 1e-12 if append else None)
        names = [k for k in cfg.output.fields if k in sim.parts.f]
        self.fields = FieldWriter(comm, str(out), cfg.scene.dim, names, append=append)
        self.interval = cfg.output.interval or cfg.time.output_interval
        self.ckpt_interval = cfg.output.checkpoint_interval or max(self.interval, cfg.time.t_end / 10)
        self.next_out = self._next(sim.t, self.interval)
        self.next_ckpt = self._next(sim.t, self.ckpt_interval)
        self.its, self.nsteps = [], 0
        self.t_wall0 = time.perf_counter()
        self.t_print = self.t_wall0
        self.liq_vol0 = None
        self.rows: list = []

    @staticmethod
    def _next(t: float, every: float) -> float:
        return (math.floor(t / every + 1e-9) + 1) * every

    def output(self, dt: float) -> None:
        sim = self.sim
        d = measure(sim)
        if self.liq_vol0 is None:
            self.liq_vol0 = d["liquid_volume"]
        row = {"t": sim.t, "R": d["R"], "P_B": d["P_B"], "P_inf": sim.p_inf.scalar(sim.t),
               "step": sim.step_no, "dt": dt,
               "ksp_its": float(np.mean(self.its)) if self.its else 0.0,
               "kinetic_energy": d["kinetic_energy"], "gas_volume": d["gas_volume"],
               "liquid_volume_drift": d["liquid_volume"] / self.liq_vol0 - 1.0
               if self.liq_vol0 else 0.0,
               "mixing": d["mixing"], "gas_umax": d["gas_umax"],
               "wall_time": time.perf_counter() - self.t_wall0}
        self.series.write_row(row)
        self.rows.append(row)
        self.its = []
        self.fields.write(sim.t, sim.step_no, sim.parts)

    def progress(self, info, force: bool = False) -> None:
        now = time.perf_counter()
        if self.quiet or self.comm.rank or (now - self.t_print < 5.0 and not force):
            return
        self.t_print = now
        el = now - self.t_wall0
        rate = self.nsteps / el if el > 0 else 0.0
        t, t_end = self.sim.t, self.cfg.time.t_end
        frac = t / t_end
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"t {t:9.4f}/{t_end:g}  dt {info.dt:.3e} ({info.limit})  step {self.sim.step_no}  "
              f"{rate:6.1f} steps/s  ksp {info.ksp_its:3d}  ETA {eta:6.0f} s", flush=True)


def _checkpoint(loop: Loop) -> None:
    from .io import save_checkpoint
    sim = loop.sim
    sim.parts.drop_ghosts()
    meta = {"t": sim.t, "step": sim.step_no, "scene": loop.cfg.scene.name,
            "scene_toml": dumps(loop.cfg.raw), "liq_vol0": loop.liq_vol0}
    save_checkpoint(loop.comm, str(loop.out / "checkpoint.h5"), sim.parts, meta)
    sim.rebuild()


def _restart(cfg: Config, path: str, comm, petsc_args: list):
    """A Simulation continued from a checkpoint, on any number of ranks."""
    from .integrator import Simulation
    from .io import load_checkpoint
    from .parallel import Decomposition
    from .particles import Particles
    fields, meta = load_checkpoint(comm, path)
    if meta.get("scene") != cfg.scene.name:
        raise InputError(f"{path}: checkpoint of scene '{meta.get('scene')}', "
                         f"not of '{cfg.scene.name}'")
    x_all = np.concatenate(comm.allgather(fields["x"]))
    dec = Decomposition.from_points(x_all, comm.size, cfg.domain.lower, cfg.domain.upper,
                                    cfg.domain.periodic)
    parts = Particles(cfg.scene.dim, fields)
    sim = Simulation(cfg, comm, petsc_args, parts=parts, dec=dec)
    sim.t, sim.step_no = float(meta["t"]), int(meta["step"])
    return sim, meta


def _summary(loop: Loop, args) -> dict:
    from .rp import problem_from_config
    from .validate import compare
    cfg, sim, comm = loop.cfg, loop.sim, loop.comm
    wall = time.perf_counter() - loop.t_wall0
    n_total = comm.allreduce(sim.parts.n_owned)
    out = {"scene": cfg.scene.name, "scene_file": str(Path(cfg.source).resolve()),
           "overrides": list(args.set), "ranks": comm.size, "particles": n_total,
           "steps": sim.step_no, "t_end": sim.t, "wall_time_s": wall,
           "particle_steps_per_s_per_rank": n_total * loop.nsteps / max(wall, 1e-9) / comm.size}
    problem = problem_from_config(cfg)
    if problem is not None and loop.rows:
        ser = {k: np.array([r[k] for r in loop.rows]) for k in ("t", "R", "P_B")}
        out["errors"] = compare(ser, problem, cfg.reference.window)
        out["reference"] = cfg.reference.model
        out["window"] = list(cfg.reference.window) if cfg.reference.window else None
    return out


def _print_summary(s: dict) -> None:
    print(f"done: {s['steps']} steps to t = {s['t_end']:.4g} in {s['wall_time_s']:.1f} s on "
          f"{s['ranks']} rank(s), {s['particles']} particles, "
          f"{s['particle_steps_per_s_per_rank']:.3g} particle-steps/s/rank")
    e = s.get("errors")
    if e:
        w = s.get("window") or [0.0, s["t_end"]]
        print(f"errors against {s['reference']} over t in [{w[0]:.4g}, {min(w[1], s['t_end']):.4g}]"
              f" (relative to the reference's excursion):")
        print(f"  e_R = {e['e_R_2']:.4f} (max-norm {e['e_R_max']:.4f})   "
              f"e_P = {e['e_P_2']:.4f} (max-norm {e['e_P_max']:.4f})")


def run(cfg: Config, args, petsc_args: list, comm) -> int:
    """Run a scene to ``time.t_end``; returns the exit status."""
    from .integrator import Simulation
    out = Path(args.out or f"runs/{cfg.scene.name}")
    _prepare_dir(cfg, out, comm, bool(args.restart))
    stop = _Stop()
    sim, meta = (_restart(cfg, args.restart, comm, petsc_args) if args.restart
                 else (Simulation(cfg, comm, petsc_args), {}))
    loop = Loop(cfg, sim, out, comm, args.quiet)
    loop.liq_vol0 = meta.get("liq_vol0")
    n_total = comm.allreduce(sim.parts.n_owned)
    if comm.rank == 0 and not args.quiet:
        print(f"{cfg.scene.name}: {n_total} particles on {comm.size} rank(s), dx {cfg.scene.dx:g}, "
              f"h {sim.h:.4g}, t {sim.t:g} -> {cfg.time.t_end:g}, output to {out}", flush=True)
    if sim.t == 0:
        loop.output(0.0)
    t_end = cfg.time.t_end
    info = None
    while sim.t < t_end * (1 - 1e-12):
        sim.t_stop = min(loop.next_out, t_end)
        info = sim.step()
        loop.nsteps += 1
        loop.its.append(info.ksp_its)
        if sim.t >= loop.next_out * (1 - 1e-12) or sim.t >= t_end * (1 - 1e-12):
            loop.output(info.dt)
            loop.next_out = Loop._next(sim.t, loop.interval)
        if sim.t >= loop.next_ckpt * (1 - 1e-12):
            _checkpoint(loop)
            loop.next_ckpt = Loop._next(sim.t, loop.ckpt_interval)
        loop.progress(info)
        if comm.allreduce(stop.flag, op=_lor()):
            _checkpoint(loop)
            if comm.rank == 0:
                print(f"stopped by signal at t = {sim.t:.6g} (step {sim.step_no}); checkpoint "
                      f"written. Resume with: python -m cisph_par run {cfg.source} --out {out} "
                      f"--restart {out / 'checkpoint.h5'}", flush=True)
            return 0
    _checkpoint(loop)
    summary = _summary(loop, args)
    if comm.rank == 0:
        tmp = out / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, default=_json_default))
        os.replace(tmp, out / "summary.json")
        if not args.quiet:
            _print_summary(summary)
    return 0


def _lor():
    from mpi4py import MPI
    return MPI.LOR


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
