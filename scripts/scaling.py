#!/usr/bin/env python3
"""Scaling benchmark: a step split into local work, halo exchange, PPE set-up and PPE solve,
with the messages, bytes and collectives behind each, and AMG iterations against N.

    # driver: one mpirun per rank count, prints the tables (docs/scaling.md)
    python scripts/scaling.py --ranks 1,2,4,8 [--dxs 0.0625,0.03125] [--steps 5] [--json F]
    # or in the MPI world it is given (one rank count)
    mpirun -n 2 python scripts/scaling.py [--dxs 0.03125]

Scene: the planar bubble (``config/planar_rp_1000.toml``) on a square-ish domain of width
``W = 6`` (periodic in x; gas 0 <= y < 2.5, liquid to y = 6, a wall of 4 layers), refined in
``dx``; so N grows by refinement at fixed geometry, and RCB cuts both axes from 4 ranks on
(a widened strip, as in bench_step.py, would only ever be cut across x).

Instrumentation, all from this script (no core module changes): ``Halo.update`` and
``exchange._alltoallv`` are wrapped (time, rows, bytes, destinations), ``Simulation.rebuild``
is wrapped (a neighbour rebuild is booked apart), the communicator is an ``Intracomm``
subclass that counts each Python-level collective by calling function, and PETSc's own
event log gives PCSetUp / KSPSolve time, messages, bytes and reductions.

Per step and rank: local = total - halo - rebuild - PPE rows - matrix fill - AMG set-up -
KSP solve. "PPE rows" is the numpy assembly (``timers["ppe_assembly"]``), "matrix fill" the
PETSc value copy (``timers["ppe_solve"]`` less the KSPSolve event), "AMG set-up" the PCSetUp
event, "KSP solve" KSPSolve less PCSetUp (PETSc's events are inclusive). Reported: the median
over the timed steps of the slowest rank, per part.

After the timed steps, on the last step's matrix and right-hand side, fresh KSPs (BiCGSTAB,
the scene's rtol) compare preconditioners from the step's initial guess and from zero:
GAMG, hypre BoomerAMG, GAMG set up again with ``-pc_gamg_reuse_interpolation``, and GAMG /
BoomerAMG lagged (the preconditioner built on the matrix of the first timed step).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import collections
import json
import shlex
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional

import numpy as np

from bench_step import md_table, worker_rows  # noqa: E402 (this folder is on sys.path)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(ROOT, "src"))

WIDTH = 6.0
PARTS = ("local", "halo", "wait", "rebuild", "ppe_rows", "mat_fill", "amg_setup", "ksp_solve",
         "total")
COLLECTIVES = ("allreduce", "Allreduce", "allgather", "Allgather", "exscan", "Exscan", "bcast",
               "Bcast", "Barrier", "barrier", "gather", "Gather", "Alltoall", "Alltoallv",
               "alltoall", "scan", "Scan")
PC_VARIANTS = ("gamg", "hypre", "gamg reuse-interp", "gamg lagged", "hypre lagged")


# ============================================================================ instrumentation
class Tally:
    """Running per-rank totals; a step's numbers are differences of two snapshots."""

    def __init__(self) -> None:
        self.num: Dict[str, float] = collections.defaultdict(float)
        self.coll: Dict[str, int] = collections.Counter()
        self.where = "step"            # "rebuild" while Simulation.rebuild runs
        self.split_wait = False        # a timed barrier before each exchange (--split-wait)

    def snapshot(self) -> dict:
        return {"num": dict(self.num), "coll": dict(self.coll)}


TALLY = Tally()


def counting_comm(base):
    """``base`` as an Intracomm subclass whose collectives are counted by caller (Python
    level only: PETSc's own reductions come from its event log)."""
    from mpi4py import MPI

    def wrap(name):
        meth = getattr(MPI.Intracomm, name)

        def f(self, *a, **k):
            caller = sys._getframe(1).f_code.co_name
            TALLY.coll[f"{TALLY.where}:{name}:{caller}"] += 1
            return meth(self, *a, **k)
        return f
    cls = type("CountingComm", (MPI.Intracomm,), {n: wrap(n) for n in COLLECTIVES})
    return cls(base)


def install_wrappers() -> None:
    """Wrap the halo exchange and the neighbour rebuild (timing and traffic)."""
    from cisph_par.integrator import Simulation
    from cisph_par.parallel import exchange
    upd, a2av, rebuild = exchange.Halo.update, exchange._alltoallv, Simulation.rebuild

    def update(self, parts, names):
        t0 = time.perf_counter()
        upd(self, parts, names)
        TALLY.num[f"{TALLY.where}:halo_s"] += time.perf_counter() - t0
        TALLY.num[f"{TALLY.where}:halo_calls"] += 1

    def alltoallv(comm, send, counts):
        w, n = TALLY.where, TALLY.num
        if TALLY.split_wait:        # waiting for the slowest rank, apart from the exchange
            from mpi4py import MPI
            t0 = time.perf_counter()
            MPI.COMM_WORLD.Barrier()        # (uncounted: not the code's own)
            n[f"{w}:wait_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        out = a2av(comm, send, counts)
        n[f"{w}:mpi_s"] += time.perf_counter() - t0
        c = np.asarray(counts, np.int64).copy()
        ncols = send.shape[1] if send.ndim == 2 else 1
        n[f"{w}:rows_self"] += c[comm.rank]          # periodic images to this rank: no network
        c[comm.rank] = 0
        n[f"{w}:rows_out"] += c.sum()
        n[f"{w}:bytes_out"] += 8 * ncols * c.sum()
        n[f"{w}:msgs_out"] += np.count_nonzero(c)    # point-to-point messages with data
        n[f"{w}:a2av_calls"] += 1
        return out

    def timed_rebuild(self):
        TALLY.where = "rebuild"
        t0 = time.perf_counter()
        try:
            rebuild(self)
        finally:
            TALLY.num["rebuild_s"] += time.perf_counter() - t0
            TALLY.num["rebuilds"] += 1
            TALLY.where = "step"

    exchange.Halo.update, exchange._alltoallv = update, alltoallv
    Simulation.rebuild = timed_rebuild


def capture_ppe_inputs() -> dict:
    """Keep the last PPE solve's right-hand side and initial guess (for the PC comparison).

    Also: petsc4py takes no Intracomm subclass, so the PPE solver gets the plain
    communicator, and its one Python-level collective per solve is counted here instead."""
    from mpi4py import MPI
    from cisph_par.ppe import PPESolver
    box: dict = {}
    solve, init, flags = PPESolver.solve, PPESolver.__init__, PPESolver._layout_flags

    def plain_init(self, comm, *a, **k):
        init(self, MPI.Intracomm(comm), *a, **k)

    def counted_flags(self, *a, **k):
        TALLY.coll[f"{TALLY.where}:Allreduce:_layout_flags"] += 1
        return flags(self, *a, **k)
    PPESolver.__init__, PPESolver._layout_flags = plain_init, counted_flags

    def wrapped(self, row_start, n_global, indptr, cols, vals, rhs, x0, *a, **k):
        box["rhs"] = np.array(rhs, float)
        box["x0"] = None if x0 is None else np.array(x0, float)
        return solve(self, row_start, n_global, indptr, cols, vals, rhs, x0, *a, **k)
    PPESolver.solve = wrapped
    return box


def petsc_events(PETSc) -> dict:
    """Inclusive per-rank totals of PETSc's PCSetUp and KSPSolve events."""
    out = {}
    for ev in ("PCSetUp", "KSPSolve"):
        info = PETSc.Log.Event(ev).getPerfInfo()
        for k in ("time", "count", "numMessages", "messageLength", "numReductions"):
            out[f"{ev}.{k}"] = float(info[k])
    return out


# ============================================================================ worker (MPI)
def scene_overrides(dx: float, width: float = WIDTH) -> List[str]:
    """The planar bubble at ``dx`` on [0, W) x [-4 dx, 7): a 4-layer wall at any ``dx``;
    single-rate, so each step is one PPE solve (the scene sub-steps the gas)."""
    w, y0 = repr(width), repr(-4 * dx)
    return [f"scene.dx={dx!r}", "time.substeps=1", f"domain.lower=[0.0, {y0}]", f"domain.upper=[{w}, 7.0]",
            f"region.0.shape.upper=[{w}, 2.5]", f"region.1.shape.upper=[{w}, 6.0]",
            f"wall.0.shape.lower=[0.0, {y0}]", f"wall.0.shape.upper=[{w}, 0.0]"]


def step_sample(sim, PETSc, before: Optional[dict]) -> tuple:
    """(this rank's numbers since ``before``, the new snapshot)."""
    now = {"t": sim.timing(), "ev": petsc_events(PETSc), **TALLY.snapshot(),
           "ghosts": sim.parts.n_ghost, "owned": sim.parts.n_owned}
    if before is None:
        return None, now
    d = lambda a, b: {k: a.get(k, 0) - b.get(k, 0) for k in set(a) | set(b)}   # noqa: E731
    t, ev, num = d(now["t"], before["t"]), d(now["ev"], before["ev"]), \
        d(now["num"], before["num"])
    wait = num.get("step:wait_s", 0.0)
    s = {"total": t["total"], "halo": num.get("step:halo_s", 0.0) - wait, "wait": wait,
         "rebuild": num.get("rebuild_s", 0.0), "ppe_rows": t["ppe_assembly"],
         "amg_setup": ev["PCSetUp.time"],
         "ksp_solve": ev["KSPSolve.time"] - ev["PCSetUp.time"],
         "mat_fill": t["ppe_solve"] - ev["KSPSolve.time"]}
    s["local"] = s["total"] - sum(v for k, v in s.items() if k != "total")
    s.update({k: v for k, v in num.items() if k.startswith(("step:", "rebuild"))})
    s.update({f"ev:{k}": v for k, v in ev.items()})
    s["coll"] = {k: v for k, v in d(now["coll"], before["coll"]).items() if v}
    s["ghosts"], s["owned"] = now["ghosts"], now["owned"]
    return s, now


def run_size(dx: float, args, petsc_args: List[str], comm, PETSc, box: dict) -> dict:
    from mpi4py import MPI
    from cisph_par import GAS, LIQUID, config
    from cisph_par.integrator import Simulation
    cfg = config.load(args.scene, scene_overrides(dx))
    t0 = time.perf_counter()
    sim = Simulation(cfg, comm, petsc_args)
    t_setup = comm.allreduce(time.perf_counter() - t0, MPI.MAX)
    n = sim.parts.n_owned
    ph = sim.parts.phase[:n]
    counts = [comm.allreduce(int(np.count_nonzero(ph == k))) for k in (GAS, LIQUID)]
    n_total = comm.allreduce(n)
    cols = round(WIDTH / dx)
    seam_ok = counts[0] % cols == 0 and counts[1] % cols == 0    # whole lattice rows only
    steps = args.steps if n_total < args.big else args.big_steps
    for _ in range(args.warmup):
        sim.step()
    lag = {"gamg lagged": None, "hypre lagged": None}
    if sim.ppe is not None:         # the preconditioners the lagged variants keep
        lag = {k: pc_ksp(PETSc, sim.ppe.comm, sim.ppe, k.split()[0], sim.ppe.mat) for k in lag}
    _, snap = step_sample(sim, PETSc, None)
    rows, its = [], []
    for _ in range(steps):
        MPI.COMM_WORLD.Barrier()    # (uncounted) so one rank's wait does not land in the next step's parts
        info = sim.step()
        s, snap = step_sample(sim, PETSc, snap)
        rows.append(s)
        its.append(info.ksp_its)
    pcs = compare_pcs(PETSc, sim.ppe.comm, sim.ppe, box, lag) if sim.ppe is not None and \
        args.compare else {}
    rebuild = comm.gather(split_rebuild(sim), root=0)
    allrows = comm.gather(rows, root=0)
    hw = comm.gather(halo_neighbours(sim), root=0)
    rows_ppe = sim.n_rows
    sim.ppe.close()
    return {"dx": dx, "n": n_total, "n_gas": counts[0], "n_liq": counts[1], "ppe_rows": rows_ppe,
            "ranks": comm.size, "setup_s": t_setup, "steps": steps, "seam_ok": seam_ok,
            "ksp_its": its, "per_rank": allrows, "halo_peers": hw, "pcs": pcs,
            "rebuild": rebuild, "load": os.getloadavg()[0]}


def split_rebuild(sim) -> dict:
    """One explicit neighbour rebuild, split into migration, halo build and pair search
    (this rank's seconds), and this process's peak resident memory [MB]."""
    import resource
    from mpi4py import MPI
    from cisph_par import integrator
    out = {}
    saved = {k: getattr(integrator, k) for k in ("migrate", "build_halo", "build_pairs")}

    def timed(name, fn):
        def f(*a, **k):
            t0 = time.perf_counter()
            r = fn(*a, **k)
            out[name] = time.perf_counter() - t0
            return r
        return f
    for k, fn in saved.items():
        setattr(integrator, k, timed(k, fn))
    try:
        MPI.COMM_WORLD.Barrier()
        t0 = time.perf_counter()
        sim.rebuild()
        out["total"] = time.perf_counter() - t0
    finally:
        for k, fn in saved.items():
            setattr(integrator, k, fn)
    out["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def halo_neighbours(sim) -> dict:
    """This rank's halo: ghosts received, rows sent, ranks it sends to (other than itself)."""
    c = np.asarray(sim.halo.send_counts).copy()
    self_rows = int(c[sim.comm.rank])
    c[sim.comm.rank] = 0
    return {"ghosts": int(sim.parts.n_ghost), "owned": int(sim.parts.n_owned),
            "sent_rows": int(c.sum()), "self_rows": self_rows,
            "peers": int(np.count_nonzero(c))}


# ============================================================================ PC comparison
def pc_ksp(PETSc, comm, ppe, pc: str, mat=None, extra: Optional[dict] = None) -> Any:
    """A fresh KSP like the PPE's (type, tolerances) with preconditioner ``pc``; with ``mat``,
    set up on a copy of it (so later value changes of ``mat`` do not reach it)."""
    prefix = f"scal{pc_ksp.n}_"
    pc_ksp.n += 1
    opts = PETSc.Options()
    rtol, atol, dtol, max_it = ppe.ksp.getTolerances()
    for k, v in {"ksp_type": ppe.ksp_type, "pc_type": pc, **(extra or {})}.items():
        opts[prefix + k] = v
    ksp = PETSc.KSP().create(comm=comm)
    ksp.setOptionsPrefix(prefix)
    ksp.setFromOptions()
    ksp.setTolerances(rtol=rtol, atol=atol, divtol=dtol, max_it=max_it)
    if mat is not None:
        p = mat.duplicate(copy=True)
        ksp.setOperators(p, p)
        ksp.setUp()
    return ksp


pc_ksp.n = 0


def _setup_s(PETSc, comm, ksp, a, p) -> float:
    from mpi4py import MPI
    comm.Barrier()
    t0 = time.perf_counter()
    ksp.setOperators(a, p)
    ksp.setUp()
    return comm.allreduce(time.perf_counter() - t0, MPI.MAX)


def _solve(PETSc, comm, ksp, b, x0: Optional[np.ndarray]) -> dict:
    from mpi4py import MPI
    x = b.duplicate()
    if x0 is None:
        x.set(0.0)
    else:
        x.setArray(x0)
    ksp.setInitialGuessNonzero(x0 is not None)
    ev0 = petsc_events(PETSc)
    comm.Barrier()
    t0 = time.perf_counter()
    ksp.solve(b, x)
    t = comm.allreduce(time.perf_counter() - t0, MPI.MAX)
    ev = {k: v - ev0[k] for k, v in petsc_events(PETSc).items()}
    x.destroy()
    return {"its": ksp.getIterationNumber(), "reason": int(ksp.getConvergedReason()),
            "solve_s": t, "resetups": ev["PCSetUp.count"],
            "reductions": comm.allreduce(ev["KSPSolve.numReductions"], MPI.MAX)}


def compare_pcs(PETSc, comm, ppe, box: dict, lag: dict) -> dict:
    """Each variant on the last step's matrix: set-up seconds, and iterations and solve
    seconds from the step's initial guess ("warm") and from zero ("cold")."""
    from mpi4py import MPI
    a = ppe.mat
    b = a.createVecLeft()
    b.setArray(box["rhs"])
    same = comm.allreduce(int(all(k is not None and k.getOperators()[1].getLocalSize()
                                  == a.getLocalSize() for k in lag.values())), MPI.MIN)
    out = {}
    for name in PC_VARIANTS:
        pc = name.split()[0]
        if ("lagged" in name or "reuse" in name) and not same:
            continue                # rows migrated in the timed steps: no common layout
        if "lagged" in name:
            ksp = lag[name]
            p = ksp.getOperators()[1]
            t_set = _setup_s(PETSc, comm, ksp, a, p)        # nothing to do: p is unchanged
        elif "reuse" in name:
            ksp = pc_ksp(PETSc, comm, ppe, pc, lag["gamg lagged"].getOperators()[1],
                         {"pc_gamg_reuse_interpolation": "true"})
            p = ksp.getOperators()[1]
            a.copy(p, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            t_set = _setup_s(PETSc, comm, ksp, p, p)          # new values, old prolongators
        else:
            ksp = pc_ksp(PETSc, comm, ppe, pc)
            t_set = _setup_s(PETSc, comm, ksp, a, a)
        out[name] = {"setup_s": t_set, "warm": _solve(PETSc, comm, ksp, b, box["x0"]),
                     "cold": _solve(PETSc, comm, ksp, b, None)}
        ops = ksp.getOperators()[1]
        ksp.destroy()
        if ops.handle != a.handle:
            ops.destroy()
    b.destroy()
    return out


def worker(args, petsc_args: List[str]) -> List[dict]:
    from mpi4py import MPI
    from cisph_par.petsc_options import init_petsc
    comm = counting_comm(MPI.COMM_WORLD)
    PETSc = init_petsc(petsc_args, MPI.COMM_WORLD)
    PETSc.Log.begin()               # the event log behind PCSetUp / KSPSolve numbers
    install_wrappers()
    TALLY.split_wait = args.split_wait
    box = capture_ppe_inputs()
    out = []
    for dx in args.dxs:
        try:
            row = run_size(dx, args, petsc_args, comm, PETSc, box)
        except Exception as exc:    # a diverged solver etc.: every rank raises it
            row = {"dx": dx, "ranks": comm.size, "error": str(exc).splitlines()[0]}
        if comm.rank == 0:
            out.append(row)
            msg = (f"{row['n']:,} particles, {row['steps']} steps" if "error" not in row
                   else "ERROR " + row["error"])
            print(f"  [{comm.size} rank(s)] dx {dx:g}: {msg}", file=sys.stderr, flush=True)
    return out


# ============================================================================ driver
def launch(args, ranks: int, dxs: List[float], petsc_args: List[str]) -> List[dict]:
    """Run this script as a worker under mpirun; return its rows."""
    fd, path = tempfile.mkstemp(prefix="scaling_", suffix=".json")
    os.close(fd)
    cmd = ([args.mpirun] + shlex.split(args.mpirun_args) + ["-n", str(ranks), sys.executable,
           os.path.abspath(__file__), "--worker-json", path, "--dxs",
           ",".join(repr(d) for d in dxs), "--steps", str(args.steps), "--warmup",
           str(args.warmup), "--big", str(args.big), "--big-steps", str(args.big_steps),
           "--scene", args.scene] + ([] if args.compare else ["--no-compare"]) +
           (["--split-wait"] if args.split_wait else []) + petsc_args)
    env = dict(os.environ)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    try:
        proc = subprocess.run(cmd, env=env, timeout=args.timeout, stdout=subprocess.DEVNULL)
        if proc.returncode != 0:
            return [{"ranks": ranks, "dx": d, "error": f"mpirun exit {proc.returncode}"}
                    for d in dxs]
        with open(path) as fh:
            return json.load(fh)
    except subprocess.TimeoutExpired:
        return [{"ranks": ranks, "dx": d, "error": f"timed out after {args.timeout:g} s"}
                for d in dxs]
    finally:
        os.unlink(path)


def driver(args, petsc_args: List[str]) -> List[dict]:
    """One mpirun per (size, ranks), rank counts interleaved within each size, so that a
    change in the machine's load falls on all rank counts of a size alike."""
    cores = os.cpu_count() or 1
    over = args.dxs if args.dxs_over is None else args.dxs_over
    res = []
    for dx in args.dxs:
        for r in args.ranks:
            if r <= cores or dx in over:
                res += launch(args, r, [dx], petsc_args)
    return res


# ============================================================================ report
def per_step(row: dict, key: str, over=max) -> List[float]:
    """``key`` of each timed step, reduced over the ranks (the slowest by default)."""
    ranks = row["per_rank"]
    return [over(r[s].get(key, 0.0) for r in ranks) for s in range(len(ranks[0]))]


def med(row: dict, key: str, over=max) -> float:
    return float(np.median(per_step(row, key, over)))


def mean_rank(values) -> float:
    v = list(values)
    return sum(v) / len(v)


def time_table(rows: List[dict]) -> str:
    out = []
    for r in rows:
        ms = {k: 1e3 * med(r, k) for k in PARTS}
        its = r["ksp_its"]
        out.append([f"{r['n']:,}", str(r["ranks"]), str(r["steps"]), f"{ms['total']:.0f}",
                    f"{ms['local']:.0f}", f"{ms['halo']:.1f}",
                    f"{ms['wait']:.0f}" if "wait" in r["per_rank"][0][0] and
                    r["per_rank"][0][0]["wait"] else "—",
                    f"{ms['ppe_rows'] + ms['mat_fill']:.0f}", f"{ms['amg_setup']:.0f}",
                    f"{ms['ksp_solve']:.0f}", f"{ms['rebuild']:.0f}",
                    f"{min(its)}–{max(its)}", f"{r['load']:.1f}"])
    return md_table(["particles", "ranks", "steps", "step [ms]", "local", "halo exchange",
                     "wait before halo", "PPE rows + matrix", "AMG set-up", "KSP solve", "rebuild", "KSP its",
                     "load"], out)


def traffic_table(rows: List[dict]) -> str:
    out = []
    for r in rows:
        hp = r["halo_peers"]
        g = [h["ghosts"] for h in hp]
        own = [h["owned"] for h in hp]
        ev = lambda k: med(r, f"ev:{k}")                   # noqa: E731
        setup_m = ev("PCSetUp.numMessages")
        solve_m = ev("KSPSolve.numMessages") - setup_m
        out.append([f"{r['n']:,}", str(r["ranks"]), f"{max(g):,}",
                    f"{100 * max(gi / oi for gi, oi in zip(g, own)):.1f}%",
                    str(max(h["peers"] for h in hp)),
                    f"{med(r, 'step:halo_calls'):.0f}", f"{med(r, 'step:msgs_out'):.0f}",
                    f"{med(r, 'step:bytes_out') / 1e6:.2f}",
                    f"{setup_m / 2:.0f} / {solve_m / 2:.0f}",
                    f"{ev('PCSetUp.messageLength') / 2e6:.2f} / "
                    f"{(ev('KSPSolve.messageLength') - ev('PCSetUp.messageLength')) / 2e6:.2f}",
                    f"{ev('PCSetUp.numReductions'):.0f} / "
                    f"{ev('KSPSolve.numReductions') - ev('PCSetUp.numReductions'):.0f}",
                    f"{python_collectives(r):.0f}"])
    return md_table(["particles", "ranks", "ghosts/rank (max)", "ghosts/owned (max)",
                     "peer ranks (max)", "halo updates/step", "halo messages/step/rank",
                     "halo MB/step/rank", "PETSc messages/step/rank, AMG set-up / solve",
                     "PETSc MB/step/rank, set-up / solve", "PETSc reductions/step, set-up / solve",
                     "Python collectives/step"], out)


def python_collectives(r: dict, prefix: str = "step:") -> float:
    """Collectives per step from Python (rank 0's count; every rank makes the same calls)."""
    steps = r["per_rank"][0]
    return float(np.median([sum(v for k, v in s["coll"].items() if k.startswith(prefix))
                            for s in steps]))


def collective_table(r: dict) -> str:
    """Python-level collectives per step by kind and caller (rank 0, the median step)."""
    steps = r["per_rank"][0]
    keys = sorted({k for s in steps for k in s["coll"] if k.startswith("step:")})
    out = [[k.split(":")[1], k.split(":")[2],
            f"{np.median([s['coll'].get(k, 0) for s in steps]):.0f}"] for k in keys]
    return md_table(["collective", "called from", "per step"], out)


def pc_table(rows: List[dict]) -> str:
    out = []
    for r in rows:
        for name, v in r.get("pcs", {}).items():
            out.append([f"{r['ppe_rows']:,}", str(r["ranks"]), name,
                        f"{1e3 * v['setup_s']:.0f}", str(v["warm"]["its"]),
                        f"{1e3 * v['warm']['solve_s']:.0f}", str(v["cold"]["its"]),
                        f"{1e3 * v['cold']['solve_s']:.0f}",
                        f"{v['cold']['reductions'] / max(v['cold']['its'], 1):.1f}"])
    return md_table(["PPE rows", "ranks", "preconditioner", "set-up [ms]", "its (warm)",
                     "solve [ms] (warm)", "its (from 0)", "solve [ms] (from 0)",
                     "reductions/it"], out)


def rebuild_table(rows: List[dict]) -> str:
    out = []
    for r in rows:
        rb = r.get("rebuild")
        mx = (lambda k: f"{1e3 * max(x.get(k, 0.0) for x in rb):.0f}") if rb else \
            (lambda k: "—")                                          # noqa: E731
        rss = f"{max(x['maxrss_mb'] for x in rb):,.0f}" if rb else "—"
        out.append([f"{r['n']:,}", str(r["ranks"]), f"{r['setup_s']:.1f}", mx("total"),
                    mx("migrate"), mx("build_halo"), mx("build_pairs"), rss])
    return md_table(["particles", "ranks", "Simulation set-up [s]", "one rebuild [ms]",
                     "migrate", "build_halo", "build_pairs", "peak RSS/rank [MB]"], out)


def report(res: List[dict]) -> str:
    ok = sorted((r for r in res if "error" not in r), key=lambda r: (r["n"], r["ranks"]))
    lines = ["### Step time by part (median step, slowest rank per part) [ms]", "",
             time_table(ok), "", "### Halo and messages per step", "", traffic_table(ok)]
    lines += ["", "### Set-up, one neighbour rebuild (slowest rank), memory", "",
              rebuild_table(ok)]
    if ok:
        big = max(ok, key=lambda r: (r["ranks"], r["n"]))
        lines += ["", f"### Python-level collectives per step ({big['n']:,} particles, "
                  f"{big['ranks']} ranks)", "", collective_table(big)]
    if any(r.get("pcs") for r in ok):
        lines += ["", "### Preconditioners on the last step's PPE (fresh KSPs)", "",
                  pc_table(ok)]
    bad = [r for r in ok if not r["seam_ok"]]
    lines += [f"\nWARNING: lattice rows not whole at dx {r['dx']}" for r in bad]
    lines += [f"\n{r['ranks']} rank(s), dx {r['dx']}: ERROR {r['error']}"
              for r in res if "error" in r]
    return "\n".join(lines)


def plot(res: List[dict], path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in res if "error" not in r]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for ranks, ls in ((1, "-"), (2, "--")):
        rr = sorted((r for r in ok if r["ranks"] == ranks), key=lambda r: r["n"])
        for k in ("local", "halo", "amg_setup", "ksp_solve"):
            ax.plot([r["n"] for r in rr], [1e3 * med(r, k) for r in rr], "o" + ls,
                    label=f"{k}, {ranks} rank(s)", color=f"C{PARTS.index(k)}")
    ax.set(xscale="log", yscale="log", xlabel="particles", ylabel="ms per step (slowest rank)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    for name, c in zip(PC_VARIANTS, range(5)):
        rr = sorted((r for r in ok if r["ranks"] == 1 and name in r.get("pcs", {})),
                    key=lambda r: r["n"])
        bx.plot([r["ppe_rows"] for r in rr], [r["pcs"][name]["cold"]["its"] for r in rr],
                "o-", color=f"C{c}", label=f"{name}, from 0")
        bx.plot([r["ppe_rows"] for r in rr], [r["pcs"][name]["warm"]["its"] for r in rr],
                "s:", color=f"C{c}")
    bx.set(xscale="log", xlabel="PPE rows", ylabel="BiCGSTAB iterations (dotted: warm start)")
    bx.legend(fontsize=7)
    bx.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ============================================================================ the 1e8 / 1000 model
ALPHA, BETA = 2e-6, 5e9     # assumed network: latency [s], bandwidth [B/s] per rank


def fit_lin(x, y) -> tuple:
    """Least squares ``y = a + b x``."""
    b, a = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(a), float(b)


REBUILD_EVERY = 200         # steps between neighbour rebuilds (docs/validation.md 13.4)


def measured_inputs(ok: List[dict]) -> dict:
    """The model's inputs from the measured cases (see docs/scaling.md)."""
    one = sorted((r for r in ok if r["ranks"] == 1), key=lambda r: r["n"])
    two = max((r for r in ok if r["ranks"] == 2), key=lambda r: r["n"])
    big = one[-1]
    slope = (med(big, "total") - med(big, "amg_setup") - med(big, "ksp_solve")) / big["n"]
    hp = two["halo_peers"]
    per_col = two["n"] * two["dx"] / WIDTH              # particles in one lattice column
    rb = next(r for r in reversed(one) if r.get("rebuild"))["rebuild"][0]
    rb_n = next(r for r in reversed(one) if r.get("rebuild"))["n"]
    m = {"local_s_per_particle": slope,      # all but the AMG set-up and the KSP solve
         "floor_s": max(0.0, med(one[0], "total") - slope * one[0]["n"]),
         "liquid_frac": big["ppe_rows"] / big["n"],
         "ghost_cols": max(h["ghosts"] for h in hp) / (2 * per_col),
         "bytes_per_ghost": med(two, "step:bytes_out") / max(h["sent_rows"] for h in hp),
         "updates": med(two, "step:halo_calls"), "py_allreduce": allreduces(two) + 1,
         "setup_red_fit": setup_reductions(ok),
         "its_warm": max(max(r["ksp_its"]) for r in ok),
         # one (rank, shift) pass of build_halo / one box of owner(), per particle
         "halo_pass_s": rb["build_halo"] / (2 * rb_n), "owner_pass_s": rb["migrate"] / rb_n,
         "setup_reuse_s_per_row": med(big, "amg_setup") / big["ppe_rows"],
         "ksp_s_per_row_it": med(big, "ksp_solve") / (big["ppe_rows"] * np.mean(big["ksp_its"]))}
    for name in ("gamg", "hypre"):
        v = [r for r in one if name in r.get("pcs", {})]
        if v:
            m[f"setup_full_s_per_row:{name}"] = v[-1]["pcs"][name]["setup_s"] / v[-1]["ppe_rows"]
            m[f"its_cold_fit:{name}"] = fit_lin([np.log10(r["ppe_rows"]) for r in v],
                                                [r["pcs"][name]["cold"]["its"] for r in v])
    pcs2 = two.get("pcs", {}).get("gamg", {})
    m["red_per_it"] = pcs2["cold"]["reductions"] / max(pcs2["cold"]["its"], 1) if pcs2 else 4.0
    return m


def setup_reductions(ok: List[dict]) -> tuple:
    """PETSc reductions in a step's AMG set-up against log2(ranks), at the largest size run
    on more than one rank count (they grow with the ranks: the coarse levels)."""
    n = max(r["n"] for r in ok if r["ranks"] > 1)
    rr = [r for r in ok if r["n"] == n and r["ranks"] > 1]
    if len({r["ranks"] for r in rr}) < 2:
        return (max(med(r, "ev:PCSetUp.numReductions") for r in rr), 0.0)
    return fit_lin([np.log2(r["ranks"]) for r in rr],
                   [med(r, "ev:PCSetUp.numReductions") for r in rr])


def allreduces(r: dict) -> float:
    """Python-level allreduces per step (rank 0, median step); the runner adds one more."""
    return float(np.median([sum(v for k, v in st["coll"].items()
                                if k.startswith("step:") and "llreduce" in k)
                            for st in r["per_rank"][0]]))


def model_rows(m: dict, n_total: float, ranks: List[int], dim: int = 2) -> List[List[str]]:
    out, first = [], 0.0
    for p in ranks:
        n = n_total / p
        c, s = m["ghost_cols"], n ** (1 / dim)          # halo depth, box side (spacings)
        ghosts, peers, lg = (s + 2 * c) ** dim - n, 3 ** dim - 1, np.log2(p)
        rows = m["liquid_frac"] * n
        reds = m["py_allreduce"] + m["setup_red_fit"][0] + m["setup_red_fit"][1] * lg + \
            (m["its_warm"] + 2) * m["red_per_it"]
        t = {"local": m["floor_s"] + m["local_s_per_particle"] * (n + ghosts),
             "amg": m["setup_reuse_s_per_row"] * rows,
             "ksp": m["its_warm"] * m["ksp_s_per_row_it"] * rows,
             "halo": m["updates"] * (2 * ALPHA * lg + peers * ALPHA) +
             ghosts * m["bytes_per_ghost"] / BETA,
             "red": reds * 2 * ALPHA * lg,
             # build_halo: every (rank, shift) pair over the owned particles; owner(): every box
             "rebuild": ((3 ** (dim - 1)) * p * m["halo_pass_s"] + p * m["owner_pass_s"]) * n
             / REBUILD_EVERY}
        dense = m["updates"] * p * ALPHA                 # an Alltoallv that posts all P ranks
        step = sum(t.values())
        first = step if p == ranks[0] else first
        ideal = first * ranks[0] / p
        out.append([f"{p:,}", f"{n:,.0f}", f"{ghosts:,.0f} ({100 * ghosts / n:.0f}%)",
                    str(peers), f"{m['updates'] * peers:.0f}",
                    f"{ghosts * m['bytes_per_ghost'] / 1e3:,.0f}", f"{reds:.0f}"] +
                   [f"{1e3 * t[k]:,.1f}" for k in ("local", "amg", "ksp", "halo", "red",
                                                   "rebuild")] +
                   [f"{1e3 * dense:,.0f}", f"{1e3 * step:,.0f}", f"{100 * ideal / step:.0f}%"])
    return out


def model(res: List[dict], n_total: float = 1e8) -> str:
    ok = [r for r in res if "error" not in r]
    m = measured_inputs(ok)
    head = ["ranks", "particles/rank", "ghosts/rank", "peers", "halo messages/step",
            "halo KB/step/rank", "allreduces/step", "local [ms]", "AMG set-up", "KSP solve",
            "halo", "allreduces", "rebuild (amortised)", "dense Alltoallv", "step [ms]",
            "efficiency vs 100 ranks"]
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else \
        (f"{v[0]:.3g} + {v[1]:.3g} log(x)" if isinstance(v, tuple) else str(v))  # noqa
    its = {k.split(":")[1]: v[0] + v[1] * np.log10(m["liquid_frac"] * n_total)
           for k, v in m.items() if k.startswith("its_cold_fit")}
    lines = ["### Model inputs (measured)", "", "\n".join(f"- {k}: {fmt(v)}" for k, v in m.items()),
             "", "PPE iterations from zero extrapolated to "
             f"{m['liquid_frac'] * n_total:.2g} rows: " +
             ", ".join(f"{k} {v:.1f}" for k, v in its.items())]
    for dim in (2, 3):
        lines += ["", f"### Model: {n_total:.0e} particles, {dim}D (alpha {ALPHA:g} s, "
                  f"beta {BETA:g} B/s, a rebuild every {REBUILD_EVERY} steps)", "",
                  md_table(head, model_rows(m, n_total, [100, 1000, 10_000, 100_000], dim))]
    return "\n".join(lines)


# ============================================================================ main
def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="Unrecognised -options are passed to PETSc.")
    floats = lambda s: [float(x) for x in s.split(",") if x]             # noqa: E731
    ints = lambda s: [int(x) for x in s.split(",") if x]                 # noqa: E731
    ap.add_argument("--dxs", type=floats, default=[0.0625, 0.03125, 0.015625],
                    help="particle spacings (N ~ 37/dx^2 at W = 6)")
    ap.add_argument("--dxs-over", type=floats, default=None,
                    help="spacings for the oversubscribed rank counts (default --dxs)")
    ap.add_argument("--ranks", type=ints, default=None,
                    help="driver mode: launch mpirun for each rank count (e.g. 1,2,4,8)")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--big", type=int, default=400_000, help="particles from which ...")
    ap.add_argument("--big-steps", type=int, default=2, help="... only this many timed steps")
    ap.add_argument("--no-compare", dest="compare", action="store_false",
                    help="skip the preconditioner comparison")
    ap.add_argument("--scene", default=os.path.join(ROOT, "config", "planar_rp_1000.toml"))
    ap.add_argument("--mpirun", default="mpirun")
    ap.add_argument("--mpirun-args", default="--oversubscribe")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per mpirun")
    ap.add_argument("--plot", metavar="FILE.png")
    ap.add_argument("--json", metavar="FILE", help="save all measurements")
    ap.add_argument("--from-json", metavar="FILE", help="only print the tables of saved runs (comma list)")
    ap.add_argument("--split-wait", action="store_true",
                    help="time a barrier before each halo exchange apart (the wait for the "
                         "slowest rank), so 'halo exchange' is the exchange alone")
    ap.add_argument("--model", action="store_true",
                    help="also print the 1e8-particle model derived from the measurements")
    ap.add_argument("--worker-json", help=argparse.SUPPRESS)
    args, petsc_args = ap.parse_known_args(argv)
    bad = [a for a in petsc_args if a.startswith("--")]
    if bad:
        ap.error(f"unrecognised arguments: {' '.join(bad)}")
    return args, petsc_args


def main(argv=None) -> int:
    args, petsc_args = parse(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    if args.from_json:
        res = []
        for path in args.from_json.split(","):
            with open(path) as fh:
                res += json.load(fh)
    elif args.ranks:
        res = driver(args, petsc_args)
    else:
        res = worker_rows(worker, args, petsc_args)
        if res is None:
            return 0
    print(report(res))
    if args.model:
        print("\n" + model(res))
    print(f"\n(wall time {time.perf_counter() - t0:.0f} s; load average 1 min at the end of "
          f"each size in the 'load' column, {os.cpu_count()} CPUs)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh)
    if args.plot:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
