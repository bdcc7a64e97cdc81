"""Benchmark: what surface tension and particle shifting cost in a step (circular bubble).

    python scripts/bench_interface.py [--dx 0.05,0.035] [--steps 40] [--warmup 10]
    mpirun -n 2 python scripts/bench_interface.py ...      (the same, on that many ranks)

Scene: ``config/circular_rp_10.toml`` at each ``dx``; variants run in one process, interleaved
(``--rounds``), so a shared machine's load hits them alike: the ``jump`` model (the scene's
default), ``jump`` with shifting every step (``coeff 0.1``), ``adami``, ``csf``, and no surface
tension at all. Per variant: median step time of the slowest rank, particle-steps per second per
rank, and the shares of the step spent in surface tension and shifting (``Simulation.timing``),
medians over the rounds. Prints a markdown table.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import statistics
import time

from mpi4py import MPI

VARIANTS = {
    "jump": (),
    "jump + shifting": ("shifting.coeff=0.1",),
    "adami": ("surface_tension.model=adami",),
    "csf": ("surface_tension.model=csf",),
    "no surface tension": ("surface_tension.sigma=0",),
}


def one(dx: float, extra: tuple, steps: int, warmup: int, comm) -> dict:
    from cisph_par import config
    from cisph_par.integrator import Simulation
    # no settling: it is set-up, not step cost, and would run once per variant and round
    cfg = config.load("config/circular_rp_10.toml", (f"scene.dx={dx}", "time.settle=0") + extra)
    sim = Simulation(cfg, comm, [])
    for _ in range(warmup):
        sim.step()
    before = sim.timing()
    t = []
    for _ in range(steps):
        comm.Barrier()
        t0 = time.perf_counter()
        sim.step()
        t.append(comm.allreduce(time.perf_counter() - t0, MPI.MAX))
    after = sim.timing()
    tot = after["total"] - before["total"]
    n = comm.allreduce(sim.parts.n_owned)
    if sim.ppe is not None:
        sim.ppe.ksp.destroy()
    share = {k: comm.allreduce(after[k] - before[k], MPI.MAX) / comm.allreduce(tot, MPI.MAX)
             for k in ("surface_tension", "shifting")}
    step = statistics.median(t)
    return {"n": n, "step": step, "rate": n / (comm.size * step), **share}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", default="0.05,0.035")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for dx in (float(x) for x in a.dx.split(",")):
        res = {k: [] for k in VARIANTS}
        for _ in range(a.rounds):
            for name, extra in VARIANTS.items():
                res[name].append(one(dx, extra, a.steps, a.warmup, comm))
        base = statistics.median(r["step"] for r in res["no surface tension"])
        for name, rs in res.items():
            med = {k: statistics.median(r[k] for r in rs) for k in ("step", "rate",
                                                                  "surface_tension", "shifting")}
            rows.append((dx, rs[0]["n"], name, med, med["step"] / base))
    if comm.rank == 0:
        print(f"ranks: {comm.size}; medians over {a.rounds} interleaved rounds of {a.steps} steps")
        print("| dx | particles | variant | step ms | particle-steps/s/rank | surface tension share "
              "| shifting share | step / no surface tension |")
        print("|---:|---:|---|---:|---:|---:|---:|---:|")
        for dx, n, name, m, ratio in rows:
            print(f"| {dx:g} | {n} | {name} | {1e3 * m['step']:.1f} | {m['rate']:.3g} "
                  f"| {100 * m['surface_tension']:.0f}% | {100 * m['shifting']:.0f}% "
                  f"| {ratio:.2f} |")


if __name__ == "__main__":
    main()
