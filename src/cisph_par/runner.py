"""``run``: the time loop around :class:`~cisph_par.integrator.Simulation`.

Writes into the run directory: ``scene.toml`` (the scene exactly as run, overrides applied),
``series.csv`` (one row per output time), ``fields.h5`` + ``fields.xdmf``, ``checkpoint.h5``
and ``summary.json`` (with the errors against the scene's reference, the step timers, the
output time and the mean KSP iterations). Only rank 0 prints.

SIGTERM, SIGINT and SIGUSR1 stop the run cleanly at the end of the current step: checkpoint,
files closed, exit 0 and a line saying how to resume. Under ``mpirun`` signal the rank
processes (one is enough: the flag is or-reduced) or send SIGUSR1 to ``mpirun``, which OpenMPI
forwards as it is. A SIGTERM to OpenMPI's ``mpirun`` reaches the ranks too, but ``mpirun`` then
exits 1 whatever they do and may SIGKILL a rank still writing (``odls_base_sigkill_timeout``,
1 s); the previous checkpoint survives that. A restart checks the checkpoint in full before
anything in the run directory is touched, and refuses (exit 2) one of another scene.

A run holds an exclusive lock on ``DIR/.lock`` (rank 0, ``flock``) from before it looks at the
run directory to its end: a second run into the same directory fails at once (exit 2). A
directory that already holds a run is refused unless ``--overwrite`` (the old run's files are
removed first) or ``--restart`` of that run's own checkpoint: each run has a random id, in
``DIR/run_id`` and in its checkpoints' meta, and a restart whose checkpoint's id is not the
directory's is refused.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from .config import Config, dumps
from .diagnostics import measure
from .io.guard import agreed, poisoned
from .errors import MISSED_REFERENCE, InputError, OutputFailure
from .resources import check_memory
from .restart import _restart, _restart_meta, _resume_command
from .rundir import RUN_FILES, _DirLock, _check_dir, _prepare_dir

# the columns every run writes; the scene's diagnostics (``[output] diagnostics``) add theirs
BASE_COLUMNS = ["t", "P_inf", "step", "dt", "ksp_its", "wall_time"]


def series_columns(cfg: Config) -> list:
    """``series.csv``'s columns for this scene: the base ones, then each diagnostic's."""
    from .diagnostics import DIAGNOSTICS
    return BASE_COLUMNS + [c for name in cfg.output.diagnostics for c in DIAGNOSTICS[name][1]]


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)


class _Stop:
    """SIGTERM/SIGINT/SIGUSR1 set a flag; the loop checkpoints and exits cleanly after the step.

    A repeated signal changes nothing (a batch system may signal both ``mpirun`` and the
    ranks); SIGKILL is the way to end a run at once, and leaves the last checkpoint intact.
    """

    def __init__(self):
        self.flag = False
        self._old = {sig: signal.signal(sig, self._handler) for sig in STOP_SIGNALS}

    def _handler(self, signum, frame):
        self.flag = True

    def restore(self) -> None:
        """Put back the handlers found (run() may be called more than once in a process)."""
        for sig, old in self._old.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


# any of these in a directory means it holds a run; ``--overwrite`` removes RUN_FILES (and
# their ``.tmp``), nothing else: the run's own outputs and what ``validate`` wrote from them
class Loop:
    """State of the loop that the output and the summary need."""

    def __init__(self, cfg: Config, sim, out: Path, comm, quiet: bool, redo: bool = False):
        from .io import FieldWriter, SeriesWriter
        self.cfg, self.sim, self.out, self.comm, self.quiet = cfg, sim, out, comm, quiet
        append = sim.t > 0
        # keep the row at the checkpoint's own time (it is not redone), unless the output at
        # that time failed and the checkpoint was written to redo it (``redo``)
        t_restart = (sim.t * (1 - 1e-12) - 1e-12 if redo else sim.t * (1 + 1e-12) + 1e-12)
        self.series = SeriesWriter(comm, str(out / "series.csv"), series_columns(cfg), append=append,
                                   t_restart=t_restart if append else None)
        names = [k for k in cfg.output.fields if k in sim.parts.f]
        self.fields = FieldWriter(comm, str(out), cfg.scene.dim, names, append=append,
                                  t_restart=t_restart if append else None)
        self.interval = cfg.output.interval or cfg.time.output_interval
        self.ckpt_interval = cfg.output.checkpoint_interval or max(self.interval, cfg.time.t_end / 10)
        self.next_out = self._next(sim.t, self.interval)
        self.next_ckpt = self._next(sim.t, self.ckpt_interval)
        self.its, self.nsteps = [], 0
        self.its_sum, self.its_n = 0, 0     # KSP iterations over the whole run, for the summary
        self.t_output = 0.0                 # wall seconds in fields + series + checkpoint
        self.t_wall0 = time.perf_counter()
        self.t_print = self.t_wall0
        self.liq_vol0 = None
        self.rows: list = []
        self.run_id = None                  # into every checkpoint's meta
        self.t_ckpt = sim.t if append else None   # time of the last checkpoint on disk
        self.pending = None                 # the row of an output not yet fully written

    @staticmethod
    def _next(t: float, every: float) -> float:
        return (math.floor(t / every + 1e-9) + 1) * every

    def step_done(self, info) -> None:
        self.nsteps += 1
        self.its.append(info.ksp_its)
        self.its_sum += info.ksp_its
        self.its_n += 1

    def output(self, dt: float, row: dict | None = None) -> None:
        """The series row and the fields at the current time; ``row`` given: that row (an
        output that failed before the checkpoint it is redone from)."""
        if row is None:
            row = self._row(dt)
        t0 = time.perf_counter()            # output time: series row + fields, not diagnostics
        self.pending = row                  # until both are written
        self.series.write_row(row)
        self.rows.append(row)
        self.its = []
        self.fields.write(self.sim.t, self.sim.step_no, self.sim.parts)
        self.pending = None
        self.t_output += time.perf_counter() - t0

    def _row(self, dt: float) -> dict:
        sim = self.sim
        d = measure(sim, names=self.cfg.output.diagnostics)
        if "liquid_volume" in d:
            if self.liq_vol0 is None:
                self.liq_vol0 = d["liquid_volume"]
            d["liquid_volume_drift"] = (d["liquid_volume"] / self.liq_vol0 - 1.0
                                        if self.liq_vol0 else 0.0)
        row = {"t": sim.t, "P_inf": sim.p_inf.scalar(sim.t), "step": sim.step_no, "dt": dt,
               "ksp_its": float(np.mean(self.its)) if self.its else 0.0,
               "wall_time": time.perf_counter() - self.t_wall0}
        row.update({k: d[k] for k in self.series.columns if k in d})
        return {k: v.item() if isinstance(v, np.generic) else v for k, v in row.items()}

    def close(self) -> None:
        self.series.close()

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
        limit = info.limit if info.substeps == 1 else f"{info.substeps} x {info.limit}"
        print(f"t {t:9.4f}/{t_end:g}  dt {info.dt:.3e} ({limit})  step {self.sim.step_no}  "
              f"{rate:6.1f} steps/s  ksp {info.ksp_its:3d}  ETA {eta:6.0f} s", flush=True)


def _checkpoint(loop: Loop, redo_output: bool = False) -> None:
    """Save the state; ``redo_output``: the output at this time failed, and a restart from
    this checkpoint writes it again (its row is in the meta)."""
    from .io import save_checkpoint
    t0 = time.perf_counter()
    sim = loop.sim
    sim.parts.drop_ghosts()
    meta = {"t": sim.t, "step": sim.step_no, "scene": loop.cfg.scene.name,
            "scene_toml": dumps(loop.cfg.raw), "liq_vol0": loop.liq_vol0, "run_id": loop.run_id,
            "redo_output": loop.pending if redo_output else None}
    save_checkpoint(loop.comm, str(loop.out / "checkpoint.h5"), sim.parts, meta)
    sim.rebuild()
    loop.t_ckpt = sim.t
    loop.t_output += time.perf_counter() - t0


def _save(loop: Loop) -> None:
    """A checkpoint in the loop; a failed one names the checkpoint still on disk."""
    try:
        _checkpoint(loop)
    except OutputFailure as exc:
        note = (f"the checkpoint at t = {loop.t_ckpt:.6g} is intact" if loop.t_ckpt is not None
                else "no checkpoint was written yet")
        raise OutputFailure(f"{exc}; {note}") from None


def _output(loop: Loop, dt: float, resume: str, row: dict | None = None) -> None:
    """One output; if it cannot be written, try a checkpoint of the current state (it goes
    to a temporary first, so the previous one survives) and say which one the run can
    resume from."""
    try:
        loop.output(dt, row)
    except OutputFailure as exc:
        try:
            if comm_any(loop.comm, poisoned()):    # HDF5 holds a failed file: write no more
                raise OutputFailure("")
            _checkpoint(loop, redo_output=True)     # the restart writes this output again
            note = f"checkpoint written at t = {loop.sim.t:.6g}; resume with: {resume}"
        except OutputFailure:
            note = (f"the checkpoint at t = {loop.t_ckpt:.6g} is intact" if loop.t_ckpt is not None
                    else "no checkpoint was written yet")
        raise OutputFailure(f"{exc}; {note}") from None


def _summary(loop: Loop, args) -> dict:
    from mpi4py import MPI

    from .rp import problem_from_config
    from .validate import compare
    cfg, sim, comm = loop.cfg, loop.sim, loop.comm
    wall = time.perf_counter() - loop.t_wall0
    n_total = comm.allreduce(sim.parts.n_owned)
    tm = sim.timing()
    keys = sorted(tm)                               # the same keys on every rank
    worst = np.array([tm[k] for k in keys] + [loop.t_output], dtype=float)
    comm.Allreduce(MPI.IN_PLACE, worst, op=MPI.MAX)
    out = {"scene": cfg.scene.name, "method": cfg.scene.method, "scene_file": str(Path(cfg.source).resolve()),
           "overrides": list(args.set), "ranks": comm.size, "particles": n_total,
           "steps": sim.step_no, "t_end": sim.t, "wall_time_s": wall,
           "particle_steps_per_s_per_rank": n_total * loop.nsteps / max(wall, 1e-9) / comm.size,
           "restarted_from": args.restart, "steps_this_run": loop.nsteps,
           "gas_substeps": sim.substeps_done,      # the same on every rank
           "output_time_s": float(worst[-1]),
           "timing": {k: float(v) for k, v in zip(keys, worst[:-1])},
           "ksp_its_mean": loop.its_sum / loop.its_n if loop.its_n else None}
    if loop.rows:       # the scene's diagnostics at the run's last output time
        out["diagnostics"] = {k: v for k, v in loop.rows[-1].items() if k != "wall_time"}
    problem = problem_from_config(cfg)
    ser = _whole_series(loop) if problem is not None else None
    if problem is not None and len(ser["t"]):
        out["errors"] = compare(ser, problem, cfg.reference.window)
        out["reference"] = cfg.reference.model
        out["window"] = list(cfg.reference.window) if cfg.reference.window else None
        if cfg.reference.tolerance is not None:
            from .validate import tolerance_verdict
            out["tolerance"] = cfg.reference.tolerance
            out["missed_tolerance"] = tolerance_verdict(out["errors"], cfg.reference, sim.t)
    return out


def _whole_series(loop: Loop) -> dict:
    """t, R, P_B of the whole run: the rows kept from before a restart, then this run's."""
    old = loop.comm.bcast(loop.series.kept_rows if loop.comm.rank == 0 else None)
    cols = ("t", "R", "P_B")
    rows = []
    for r in old:
        try:
            rows.append(tuple(float(r[k]) for k in cols))
        except (KeyError, TypeError, ValueError):
            continue
    rows += [tuple(float(r[k]) for k in cols) for r in loop.rows]
    arr = np.array(rows, dtype=float).reshape(-1, 3)
    return {k: arr[:, i] for i, k in enumerate(cols)}


def _print_summary(s: dict) -> None:
    gas = f" (gas: {s['steps'] + s['gas_substeps']})" if s.get("gas_substeps") else ""
    print(f"done: {s['steps']} steps{gas} to t = {s['t_end']:.4g} in {s['wall_time_s']:.1f} s on "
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
    out = Path(args.out or f"runs/{cfg.scene.name}")
    if args.restart and getattr(args, "overwrite", False):
        raise InputError("--overwrite and --restart exclude each other: a restart continues "
                         "the run in --out")
    check_memory(cfg, comm)
    if args.restart:    # the checkpoint is checked in full before anything in ``out`` changes
        _restart_meta(cfg, args.restart, comm)
    lock = _DirLock(out, comm)
    try:
        return _run_locked(cfg, args, petsc_args, comm, out)
    finally:
        lock.release()


def _run_locked(cfg: Config, args, petsc_args: list, comm, out: Path) -> int:
    from .integrator import Simulation
    if args.restart:
        sim, meta = _restart(cfg, args.restart, comm, petsc_args)
        run_id = _check_dir(out, args, meta, comm)
        _prepare_dir(cfg, out, comm, run_id)
    else:
        run_id = _check_dir(out, args, {}, comm)
        _prepare_dir(cfg, out, comm, run_id)
        sim, meta = Simulation(cfg, comm, petsc_args, progress=_settle_progress(comm, args),
                               settle_now=False), {}
    stop = _Stop()          # after PETSc and MPI are up, so no library replaces the handlers
    loop = None
    try:
        if sim.settle_pending and not _settled(sim, cfg, stop, out, comm):
            args.stopped = True
            return 0
        loop = Loop(cfg, sim, out, comm, args.quiet, redo=isinstance(meta.get("redo_output"), dict))
        loop.run_id = run_id
        return _loop(loop, sim, cfg, args, petsc_args, out, comm, stop, meta)
    finally:
        stop.restore()
        if loop is not None:
            loop.close()


def _settled(sim, cfg: Config, stop: _Stop, out: Path, comm) -> bool:
    """The gas settling before t = 0, stoppable by the stop signals; False if one came. Then
    nothing can be resumed (the run has not started): rank 0 says so in one line."""
    from .integrator import SettleStopped
    try:
        sim.settle_steps = sim.settle(cfg.time.settle, stop=lambda: stop.flag)
        return True
    except SettleStopped as exc:
        if comm.rank == 0:
            print(f"stopped by signal while the gas settled ({exc.t:.4g} of {exc.duration:g} "
                  f"time units, before t = 0): no checkpoint yet; start the run again with "
                  f"--overwrite --out {out}", flush=True)
        return False


def _settle_progress(comm, args):
    """A progress line for each tenth of the settling before t = 0 (rank 0, unless --quiet)."""
    if args.quiet or comm.rank != 0:
        return None
    t0, header = time.perf_counter(), True

    def show(t: float, duration: float, steps: int) -> None:
        nonlocal header
        wall = time.perf_counter() - t0
        if header:
            header = False
            print(f"{args.scene}: settling the gas for {duration:g} time units before t = 0, "
                  "the liquid held", flush=True)
        print(f"settling {min(t, duration):8.4f}/{duration:g}  step {steps:6d}  "
              f"{steps / wall:7.1f} steps/s  ETA {max(wall * (duration / t - 1), 0.0):6.0f} s",
              flush=True)
    return show


def _loop(loop: Loop, sim, cfg: Config, args, petsc_args: list, out: Path, comm, stop,
          meta: dict) -> int:
    loop.liq_vol0 = meta.get("liq_vol0")
    n_total = comm.allreduce(sim.parts.n_owned)
    if comm.rank == 0 and not args.quiet:
        print(f"{cfg.scene.name}: {n_total} particles on {comm.size} rank(s), dx {cfg.scene.dx:g}, "
              f"h {sim.h:.4g}, t {sim.t:g} -> {cfg.time.t_end:g}, output to {out}", flush=True)
        if sim.settle_steps:
            print(f"settled the gas for {cfg.time.settle:g} time units ({sim.settle_steps} steps, "
                  f"the liquid held) before t = 0", flush=True)
    resume = _resume_command(cfg, args, petsc_args, out, comm)
    if isinstance(meta.get("redo_output"), dict):
        _output(loop, 0.0, resume, row=meta["redo_output"])
    elif sim.t == 0:
        _output(loop, 0.0, resume)
    t_end = cfg.time.t_end
    info = None
    while sim.t < t_end * (1 - 1e-12):
        sim.t_stop = min(loop.next_out, t_end)
        info = sim.step()
        loop.step_done(info)
        if loop.nsteps == 1 and comm.rank == 0:
            _warn_unused_options()
        if sim.t >= loop.next_out * (1 - 1e-12) or sim.t >= t_end * (1 - 1e-12):
            _output(loop, info.dt, resume)
            loop.next_out = Loop._next(sim.t, loop.interval)
        if sim.t >= loop.next_ckpt * (1 - 1e-12):
            _save(loop)
            loop.next_ckpt = Loop._next(sim.t, loop.ckpt_interval)
        loop.progress(info)
        if comm.allreduce(stop.flag, op=_lor()):
            _save(loop)
            loop.close()
            args.stopped = True     # exit 0 as the contract says; a caller (sweep) can tell
            if comm.rank == 0:
                print(f"stopped by signal at t = {sim.t:.6g} (step {sim.step_no}); checkpoint "
                      f"written. Resume with: {resume}", flush=True)
            return 0
    _save(loop)
    loop.close()
    summary = _summary(loop, args)
    with agreed(comm, str(out / "summary.json"), "write the summary"):
        if comm.rank == 0:
            tmp = out / "summary.json.tmp"
            tmp.write_text(json.dumps(_strict(summary), indent=2, default=_json_default,
                                      allow_nan=False))
            os.replace(tmp, out / "summary.json")
    if comm.rank == 0:
        if not args.quiet:
            _print_summary(summary)
        if summary.get("missed_tolerance"):
            print(f"cisph_par: {summary['missed_tolerance']}", file=sys.stderr, flush=True)
    return MISSED_REFERENCE if summary.get("missed_tolerance") else 0


def _warn_unused_options() -> None:
    """After the first step every solver has read its options: name those none read (a
    misspelt ``-ppe_ksp_rtoll`` is otherwise silently ignored for the whole run)."""
    from .petsc_options import unused_options
    left = unused_options()
    if left:
        print(f"cisph_par: warning: PETSc option(s) not used by any solver: {', '.join(left)} "
              "(misspelt, or for a solver part this run does not use)", file=sys.stderr,
              flush=True)


def _lor():
    from mpi4py import MPI
    return MPI.LOR


def comm_any(comm, flag: bool) -> bool:
    """True on every rank if ``flag`` is true on any (collective)."""
    return bool(comm.allreduce(bool(flag), op=_lor()))


def _strict(v):
    """Non-finite numbers as null: strict JSON has no inf or NaN (an error relative to the
    excursion of a reference that does not move is undefined, not infinite)."""
    if isinstance(v, dict):
        return {k: _strict(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_strict(x) for x in v]
    if isinstance(v, (float, np.floating)) and not math.isfinite(v):
        return None
    return v


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
