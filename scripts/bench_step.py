#!/usr/bin/env python3
"""Benchmark: the full CI-SPH time step on the planar bubble, by size, ranks and PPE solver.

    # driver: launches itself under mpirun for each rank count and solver, prints the tables
    python scripts/bench_step.py --ranks 1,2 [--sizes 1e4,4e4,1.6e5] [--steps 30] [--plot F.png]
    # or in the MPI world it is given (one rank count; PETSc options pass through)
    mpirun -n 2 python scripts/bench_step.py [--sizes 4e4] [-ppe_ksp_type gmres ...]

Scene: ``config/planar_rp_1000.toml`` at ``dx = 0.05``, widened in x (periodic) to about the
requested particle count: ``domain.upper``, both regions' and the wall's box ``upper`` x are set
to ``W``, a whole number of lattice columns pairs, ``W`` from the particles per unit width of a
``W = 1`` build, single-rate (``time.substeps = 1``: each timed step one PPE solve) unless
``--substeps K`` lets the gas sub-step (then a timed step is one liquid step with its PPE solve
and its gas sub-steps, and the table adds the gas's particle-steps per second, the PPE counted
once per liquid step).

Per size: ``--warmup`` steps, then ``--steps`` timed steps. ``Simulation.timing()`` is read
after every step, so each step gives per-rank seconds in neighbours / PPE assembly / PPE solve /
rest. Step time = median over the timed steps of the slowest rank's step time;
particle-steps/s/rank = particles / (ranks * step time). Shares = each part's time summed over
the timed steps, the maximum over ranks, over the slowest rank's total (so they need not add
to exactly 100%). KSP iterations: mean over the timed solves. Parallel efficiency = rate per
rank on R ranks / rate per rank on 1 rank, same size. Also measured: one explicit
``Simulation.rebuild()`` (migration + halo + pair list + row numbering; few or none happen
in the timed steps, since the flow starts at rest) and one ``FieldWriter.write`` of the
scene's output fields (median of ``--writes``), with its share of wall time at the scene's
output interval: ``write / (interval/dt * step + write)``.

Solver comparison (driver only): at ``--solver-size``, each variant in its own mpirun
(PETSc options are process-global), the default (the scene's BiCGSTAB + GAMG) in the same
run; reported as ratios against the default at the same rank count, medians over
``--solver-repeat`` interleaved rounds.

The machine may be shared: the load average before/after each run is recorded and printed.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(ROOT, "src"))

PARTS = ("neighbours", "ppe_assembly", "ppe_solve", "gas_substeps", "rest", "total")
SOLVERS: Dict[str, List[str]] = {          # name -> PETSc args (prefix ppe_)
    "bcgs+gamg (default)": [],
    "gmres+hypre": ["-ppe_ksp_type", "gmres", "-ppe_pc_type", "hypre"],
    "cg+gamg": ["-ppe_ksp_type", "cg", "-ppe_pc_type", "gamg"],
    "bcgs+bjacobi": ["-ppe_pc_type", "bjacobi"],
}
DEFAULT_SOLVER = "bcgs+gamg (default)"


# ============================================================================ worker (MPI)
def scene_overrides(dx: float, width: float) -> List[str]:
    w = repr(width)
    return [f"scene.dx={dx!r}", f"domain.upper=[{w}, 7.0]", f"region.0.shape.upper=[{w}, 2.5]",
            f"region.1.shape.upper=[{w}, 6.0]", f"wall.0.shape.upper=[{w}, 0.0]"]


def width_for(scene: str, dx: float, target: int) -> float:
    """Periodic width W (a multiple of 2 dx) giving about ``target`` particles.

    The count must be exactly W times that of W = 1: some widths (7.8, 15.6 at dx = 0.05) lose
    the last particle of every shifted row of the staggered gas lattice at the periodic seam,
    which leaves a defect that blows up the gas there; those widths are skipped.
    """
    from cisph_par import config
    from cisph_par.scene import build

    def count(w):
        return len(build(config.load(scene, scene_overrides(dx, w))).x)
    per_width = count(1.0)
    step = 2 * dx
    k0 = max(1, round(target / per_width / step))
    for dk in sorted(range(-k0 + 1, k0 + 1), key=lambda d: (abs(d), -d)):
        w = round((k0 + dk) * step, 10)
        if count(w) == round(per_width * w):
            return w
    raise RuntimeError(f"no width with a seamless lattice near {target} particles")


def bench_size(scene: str, dx: float, target: int, args, petsc_args: List[str], comm) -> dict:
    from mpi4py import MPI
    from cisph_par import config
    from cisph_par.integrator import Simulation
    width = width_for(scene, dx, target)
    cfg = config.load(scene, scene_overrides(dx, width) + [f"time.substeps={args.substeps}"])
    t0 = time.perf_counter()
    sim = Simulation(cfg, comm, petsc_args)
    t_setup = comm.allreduce(time.perf_counter() - t0, MPI.MAX)
    n_total = comm.allreduce(sim.parts.n_owned)
    n_owned = comm.allgather(sim.parts.n_owned)
    for _ in range(args.warmup):
        sim.step()
    prev = sim.timing()
    per_step, its, dts, ks = [], [], [], []
    pattern0 = sim.pattern
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(args.steps):
        info = sim.step()
        now = sim.timing()
        per_step.append([now[k] - prev[k] for k in PARTS])
        prev = now
        its.append(info.ksp_its)
        dts.append(info.dt)
        ks.append(info.substeps)
    cpu_frac = comm.allreduce((time.process_time() - cpu0) / (time.perf_counter() - wall0),
                              MPI.MIN)
    rebuilds = sim.pattern - pattern0
    # one explicit neighbour rebuild (collective), slowest rank
    comm.Barrier()
    t0 = time.perf_counter()
    sim.rebuild()
    t_rebuild = comm.allreduce(time.perf_counter() - t0, MPI.MAX)
    writes = bench_write(sim, cfg, args.writes, comm) if args.writes > 0 else []
    steps = comm.gather(np.asarray(per_step), root=0)
    if sim.ppe is not None:
        sim.ppe.ksp.destroy()
    if comm.rank != 0:
        return {}
    steps = np.asarray(steps)                      # (ranks, steps, parts)
    slowest = steps[:, :, PARTS.index("total")].max(axis=0)
    t_step = float(np.median(slowest))
    sums = steps.sum(axis=1)                       # (ranks, parts)
    shares = {k: float(sums[:, i].max() / sums[:, -1].max()) for i, k in enumerate(PARTS[:-1])}
    dt = float(np.median(dts))
    interval = cfg.output.interval or cfg.time.output_interval
    t_write = float(np.median(writes)) if writes else float("nan")
    steps_per_out = interval / dt
    return {"target": target, "width": width, "n": n_total, "ranks": comm.size,
            "n_owned": n_owned, "setup_s": t_setup, "steps": args.steps,
            "t_step": t_step, "t_step_mean": float(np.mean(slowest)),
            "rate": n_total / (comm.size * t_step), "shares": shares, "cpu_frac": cpu_frac,
            "gas_steps": float(np.mean(ks)),
            "gas_rate": n_total * float(np.mean(ks)) / (comm.size * t_step),
            "part_ms": {k: float(1e3 * np.median(steps[:, :, i].max(axis=0)))
                        for i, k in enumerate(PARTS)},
            "ksp_its": float(np.mean(its)), "ksp_its_max": int(max(its)), "dt": dt,
            "rebuilds_in_timed": rebuilds, "t_rebuild": t_rebuild,
            "t_write": t_write, "writes": writes, "output_interval": interval,
            "steps_per_output": steps_per_out,
            "write_share": t_write / (steps_per_out * t_step + t_write) if writes else None}


def bench_write(sim, cfg, k: int, comm) -> List[float]:
    """Seconds of ``k`` FieldWriter.write calls (slowest rank), into a scratch directory."""
    from mpi4py import MPI
    from cisph_par.io import FieldWriter
    d = tempfile.mkdtemp(prefix="bench_step_out_", dir=os.environ.get("TMPDIR", "/tmp")) \
        if comm.rank == 0 else None
    d = comm.bcast(d)
    out = []
    try:
        names = [n for n in cfg.output.fields if n in sim.parts.f]
        fw = FieldWriter(comm, d, cfg.scene.dim, names)
        for j in range(k):
            comm.Barrier()
            t0 = time.perf_counter()
            fw.write(sim.t + j * 1e-3, sim.step_no + j, sim.parts)
            out.append(comm.allreduce(time.perf_counter() - t0, MPI.MAX))
    finally:
        comm.Barrier()
        if comm.rank == 0:
            shutil.rmtree(d, ignore_errors=True)
    return out


def worker(args, petsc_args: List[str]) -> List[dict]:
    from mpi4py import MPI
    import cisph_par.io  # noqa: F401  (parallel h5py before anything else imports h5py)
    comm = MPI.COMM_WORLD
    load0 = os.getloadavg()[0]
    rows = []
    for target in args.sizes:
        try:
            row = bench_size(args.scene, args.dx, target, args, petsc_args, comm)
        except Exception as exc:    # a diverged solver etc.: every rank raises it
            row = {"target": target, "ranks": comm.size, "error": str(exc).splitlines()[0]}
        if comm.rank == 0:
            row["petsc_args"] = petsc_args
            row["load"] = [load0, os.getloadavg()[0]]
            rows.append(row)
            print(f"  [{comm.size} rank(s)] {row.get('n', target):,} particles: "
                  + (f"{1e3 * row['t_step']:.1f} ms/step, {row['ksp_its']:.1f} its"
                     if "error" not in row else "ERROR " + row["error"]),
                  file=sys.stderr, flush=True)
    return rows


# ============================================================================ driver
def launch(args, ranks: int, sizes: List[int], petsc_args: List[str]) -> List[dict]:
    """Run this script as a worker under mpirun; return its rows."""
    fd, path = tempfile.mkstemp(prefix="bench_step_", suffix=".json")
    os.close(fd)
    cmd = ([args.mpirun] + shlex.split(args.mpirun_args) + ["-n", str(ranks),
           sys.executable, os.path.abspath(__file__), "--worker-json", path,
           "--sizes", ",".join(str(s) for s in sizes), "--steps", str(args.steps),
           "--warmup", str(args.warmup), "--writes", str(args.writes),
           "--scene", args.scene, "--dx", repr(args.dx),
           "--substeps", str(args.substeps)] + petsc_args)
    env = dict(os.environ)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    try:
        proc = subprocess.run(cmd, env=env, timeout=args.timeout, stdout=subprocess.DEVNULL)
        if proc.returncode != 0:
            return [{"ranks": ranks, "target": s, "petsc_args": petsc_args,
                     "error": f"mpirun exit status {proc.returncode}"} for s in sizes]
        with open(path) as fh:
            return json.load(fh)
    except subprocess.TimeoutExpired:
        return [{"ranks": ranks, "target": s, "petsc_args": petsc_args,
                 "error": f"timed out after {args.timeout:g} s"} for s in sizes]
    finally:
        os.unlink(path)


def driver(args, petsc_args: List[str]) -> dict:
    res: dict = {"main": [], "solvers": []}
    for r in args.ranks:
        res["main"] += launch(args, r, args.sizes, petsc_args)
    if args.solvers:
        names = [DEFAULT_SOLVER] + [s for s in args.solvers if s != DEFAULT_SOLVER]
        for rnd in range(args.solver_repeat):
            for r in args.ranks:
                for name in names:
                    for row in launch(args, r, [args.solver_size], petsc_args + SOLVERS[name]):
                        row.update(solver=name, round=rnd)
                        res["solvers"].append(row)
    return res


# ============================================================================ report
def md_table(header: List[str], rows: List[List[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def pct(x) -> str:
    return "—" if x is None else f"{100 * x:.0f}%"


def report(res: dict) -> str:
    main = [r for r in res["main"] if "error" not in r]
    base = {r["target"]: r for r in main if r["ranks"] == 1}
    lines = ["### Step time, planar bubble (dx = 0.05), by size and ranks", ""]
    rows = []
    for r in sorted(main, key=lambda r: (r["target"], r["ranks"])):
        b = base.get(r["target"])
        eff = r["rate"] / b["rate"] if b and r["ranks"] > 1 else None
        s = r["shares"]
        rows.append([f"{r['n']:,}", str(r["ranks"]), f"{r['rate']:,.0f}",
                     f"{1e3 * r['t_step']:.1f}", pct(s["neighbours"]), pct(s["ppe_assembly"]),
                     pct(s["ppe_solve"]), pct(s["rest"]), f"{r['ksp_its']:.1f}", pct(eff),
                     f"{r['cpu_frac']:.2f}"])
        if r.get("gas_steps", 1) > 1:
            rows[-1] += [pct(s.get("gas_substeps")), f"{r['gas_steps']:.1f}",
                         f"{r['gas_rate']:,.0f}"]
    multi = any(r.get("gas_steps", 1) > 1 for r in main)
    lines.append(md_table(["particles", "ranks", "particle-steps/s/rank", "step [ms]",
                           "neighbours", "PPE assembly", "PPE solve", "rest",
                           "KSP its/solve", "parallel eff.", "CPU/wall"]
                          + (["gas sub-steps", "gas steps/step", "particle gas-steps/s/rank"]
                             if multi else []),
                          rows))
    lines.append("\nCPU/wall: process CPU time over wall time in the timed steps, lowest rank; "
                 "well below 1 means the rank was waiting for a CPU (shared machine).")
    for r in res["main"]:
        if "error" in r:
            lines.append(f"\n{r['ranks']} rank(s), ~{r['target']:,}: ERROR {r['error']}")
    # output and rebuild cost
    lines += ["", "### Output (one FieldWriter.write) and neighbour rebuild", ""]
    rows = []
    for r in sorted(main, key=lambda r: (r["target"], r["ranks"])):
        rows.append([f"{r['n']:,}", str(r["ranks"]), f"{1e3 * r['t_write']:.1f}",
                     f"{r['dt']:.3g}", f"{r['steps_per_output']:.0f}",
                     f"{100 * r['write_share']:.2f}%" if r.get("write_share") is not None else "—",
                     f"{1e3 * r['t_rebuild']:.1f}", str(r["rebuilds_in_timed"]),
                     f"{r['setup_s']:.1f}"])
    lines.append(md_table(["particles", "ranks", "write [ms]", "dt",
                           "steps per output (0.5)", "write share of wall",
                           "one rebuild [ms]", "rebuilds in timed steps", "set-up [s]"], rows))
    # solvers
    sol = res.get("solvers") or []
    if sol:
        lines += ["", "### PPE solver at ~{:,} particles, ratios against bcgs+gamg (same ranks)"
                  .format(sol[0]["target"]), ""]
        rows = []
        for ranks in sorted({r["ranks"] for r in sol}):
            names = list(dict.fromkeys(r["solver"] for r in sol if r["ranks"] == ranks))
            rounds = sorted({r["round"] for r in sol})
            for name in names:
                ratios_step, ratios_solve, t_steps, its = [], [], [], []
                err = None
                for rnd in rounds:
                    get = {r["solver"]: r for r in sol if r["ranks"] == ranks and r["round"] == rnd}
                    v, d = get.get(name), get.get(DEFAULT_SOLVER)
                    if v is None or "error" in v:
                        err = v["error"] if v else "missing"
                        continue
                    t_steps.append(v["t_step"])
                    its.append(v["ksp_its"])
                    if d is not None and "error" not in d:
                        ratios_step.append(v["t_step"] / d["t_step"])
                        ratios_solve.append(v["part_ms"]["ppe_solve"] / d["part_ms"]["ppe_solve"])
                med = statistics.median
                if not t_steps:
                    rows.append([name, str(ranks), "ERROR: " + str(err), "", "", "", ""])
                    continue
                args_s = " ".join(SOLVERS[name]) or "(scene: bcgs, gamg)"
                rows.append([name, str(ranks), f"`{args_s}`", f"{1e3 * med(t_steps):.1f}",
                             f"{med(ratios_step):.2f}" if ratios_step else "—",
                             f"{med(ratios_solve):.2f}" if ratios_solve else "—",
                             f"{med(its):.1f}"])
        lines.append(md_table(["solver", "ranks", "PETSc args", "step [ms]",
                               "step / default", "PPE solve / default", "KSP its/solve"], rows))
    # aims
    lines += ["", "### Against the aims", ""]
    mid = [r for r in main if r["ranks"] == 1]
    if mid:
        mids = sorted({r["target"] for r in main})
        m = mids[len(mids) // 2]
        for r in main:
            if r["target"] == m:
                lines.append(f"- rate at {r['n']:,} particles, {r['ranks']} rank(s): "
                             f"{r['rate']:,.0f} particle-steps/s/rank (aim >= 100,000)")
        big = max(mids)
        for r in main:
            if r["target"] == big and r["ranks"] > 1 and big in base:
                lines.append(f"- {r['ranks']}-rank efficiency at {r['n']:,}: "
                             f"{pct(r['rate'] / base[big]['rate'])} (aim >= 80%)")
        for ranks in sorted({r["ranks"] for r in main}):
            rr = sorted((r for r in main if r["ranks"] == ranks), key=lambda r: r["n"])
            if len(rr) > 1 and rr[0]["ksp_its"] > 0:
                lines.append(f"- KSP iterations {rr[0]['n']:,} -> {rr[-1]['n']:,}, {ranks} rank(s): "
                             f"{rr[0]['ksp_its']:.1f} -> {rr[-1]['ksp_its']:.1f} "
                             f"(x{rr[-1]['ksp_its'] / rr[0]['ksp_its']:.2f}; aim <= 1.5)")
    loads = [x for r in res["main"] + sol for x in r.get("load", [])]
    if loads:
        lines.append(f"- load average (1 min) around the runs: {min(loads):.2f}–{max(loads):.2f} "
                     f"on {os.cpu_count()} CPUs")
    return "\n".join(lines)


def plot(res: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    main = [r for r in res["main"] if "error" not in r]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for ranks in sorted({r["ranks"] for r in main}):
        rr = sorted((r for r in main if r["ranks"] == ranks), key=lambda r: r["n"])
        ax.plot([r["n"] for r in rr], [r["rate"] for r in rr], "o-", label=f"{ranks} rank(s)")
    ax.axhline(1e5, color="grey", ls="--", lw=0.8, label="aim 1e5")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("particles")
    ax.set_ylabel("particle-steps / s / rank")
    ax.set_title("CI-SPH step, planar bubble, dx = 0.05")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


# ============================================================================ main
def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="Unrecognised -options are passed to PETSc.")
    ints = lambda s: [int(float(x)) for x in s.split(",") if x]          # noqa: E731
    ap.add_argument("--sizes", type=ints, default=[10_000, 40_000, 160_000])
    ap.add_argument("--ranks", type=ints, default=None,
                    help="driver mode: launch mpirun for each rank count (e.g. 1,2)")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--writes", type=int, default=3, help="FieldWriter.write calls (0: skip)")
    ap.add_argument("--scene", default=os.path.join(ROOT, "config", "planar_rp_1000.toml"))
    ap.add_argument("--dx", type=float, default=0.05)
    ap.add_argument("--substeps", type=int, default=1,
                    help="time.substeps (1: single-rate, each step one PPE solve)")
    ap.add_argument("--solvers", default=",".join(SOLVERS),
                    help=f"comma list from {list(SOLVERS)}; '' to skip (driver only)")
    ap.add_argument("--solver-size", type=lambda s: int(float(s)), default=40_000)
    ap.add_argument("--solver-repeat", type=int, default=2)
    ap.add_argument("--mpirun", default="mpirun")
    ap.add_argument("--mpirun-args", default="--oversubscribe")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mpirun")
    ap.add_argument("--plot", metavar="FILE.png")
    ap.add_argument("--json", metavar="FILE", help="save all measurements")
    ap.add_argument("--worker-json", help=argparse.SUPPRESS)
    args, petsc_args = ap.parse_known_args(argv)
    bad = [a for a in petsc_args if a.startswith("--")]
    if bad:
        ap.error(f"unrecognised arguments: {' '.join(bad)}")
    args.solvers = [s for s in args.solvers.split(",") if s]
    unknown = [s for s in args.solvers if s not in SOLVERS]
    if unknown:
        ap.error(f"--solvers: unknown {unknown}; choose from {list(SOLVERS)}")
    return args, petsc_args


def worker_rows(worker, args, petsc_args):
    """Run ``worker(args, petsc_args)`` on this rank of an mpirun, aborting the job on an error
    (a rank left alone would hang its peers). Rank 0 writes the rows to ``--worker-json`` when
    a driver asked for it. Returns the rows on rank 0 when they are to be reported here, else
    None (the caller then just exits 0)."""
    from mpi4py import MPI
    try:
        rows = worker(args, petsc_args)
    except BaseException:
        import traceback
        traceback.print_exc()
        MPI.COMM_WORLD.Abort(1)
    if MPI.COMM_WORLD.rank != 0:
        return None
    if args.worker_json:
        with open(args.worker_json, "w") as fh:
            json.dump(rows, fh)
        return None
    return rows


def main(argv=None) -> int:
    args, petsc_args = parse(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    if args.ranks:
        res = driver(args, petsc_args)
    else:
        rows = worker_rows(worker, args, petsc_args)
        if rows is None:
            return 0
        res = {"main": rows, "solvers": []}
    print(report(res))
    print(f"\n(benchmark wall time {time.perf_counter() - t0:.0f} s; {args.warmup} warm-up + "
          f"{args.steps} timed steps per case; step time = median over steps of the slowest rank)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    if args.plot:
        plot(res, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
