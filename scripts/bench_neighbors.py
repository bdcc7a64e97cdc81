#!/usr/bin/env python3
"""Benchmark: neighbour build, kernel values and one SPH sum on 2D square lattices.

    PYTHONPATH=src python3 scripts/bench_neighbors.py [--sizes 1e4 1e5 1e6] [--repeat 3]

Per size: a square lattice of n particles (dx = 1), h = 1.3 dx, Wendland C2 (rc = 2.6 dx),
all particles owned (no ghosts); the sum is number density + divergence of ``u = x``.

Times: best of ``--repeat`` runs, wall clock (``time.perf_counter``), in steady state: each
run reuses the previous run's pair and kernel buffers (``build_pairs(reuse=...)``,
``pair_kernel(out=...)``) as a time loop does; "cold" is the first build, into fresh
memory. The CPU-time rate uses ``time.process_time`` (less inflated on a shared machine).

Memory: resident high-water mark, measured in a fresh child process (``--rss-child``):
``VmHWM`` after the stage minus ``VmRSS`` before the build (``/proc/self/status``; the same
quantity as ``ru_maxrss``, which Linux would inherit from the parent), divided by n.
"build" = ``build_pairs`` alone; "build+kernel+sum" with all results alive.

Extension point: ``bench_one(n, comm)`` returns one row (a dict); ``COLUMNS`` lists the
printed columns. Parallel variants (2 ranks, halo exchange) add keys to the row and columns
to ``COLUMNS``; with ``comm=None`` it runs serially.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import os
import subprocess
import sys
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from cisph_par.physics.numerics import scatter_sum  # noqa: E402
from cisph_par.kernels import get_kernel  # noqa: E402
from cisph_par.neighbors import build_pairs, pair_kernel  # noqa: E402

H_FACTOR = 1.3
KERNEL = "wendland_c2"

# (key, header, format) of the printed markdown table.
COLUMNS: List[Tuple[str, str, str]] = [
    ("n", "particles", "{:,}"),
    ("pairs", "pairs", "{:,}"),
    ("pairs_per_particle", "pairs/particle", "{:.1f}"),
    ("t_cold", "build, cold [s]", "{:.3f}"),
    ("t_build", "build [s]", "{:.3f}"),
    ("t_kernel", "pair_kernel [s]", "{:.3f}"),
    ("t_sum", "sum [s]", "{:.3f}"),
    ("rate_build", "build [Mpairs/s]", "{:.1f}"),
    ("rate_build_sum", "build+sum [Mpairs/s]", "{:.1f}"),
    ("rate_build_sum_cpu", "build+sum, CPU time [Mpairs/s]", "{:.1f}"),
    ("mem_build", "peak RSS build [B/particle]", "{:.0f}"),
    ("mem_total", "peak RSS build+kernel+sum [B/particle]", "{:.0f}"),
]


def square_lattice(n: int, dx: float = 1.0) -> np.ndarray:
    """About n particles on a square lattice of spacing dx, shape (side^2, 2)."""
    side = max(int(round(np.sqrt(n))), 1)
    g = np.arange(side) * dx
    return np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)


def _sums(pairs, w: np.ndarray, dw: np.ndarray, x: np.ndarray, V: np.ndarray, n: int,
          w0: float) -> tuple:
    """Number density ``W(0) + sum W`` and the SPH divergence ``-sum V u_ab . grad W`` of
    ``u = x``: the kind of pair sum a step makes."""
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    rij = x[i] - x[j]
    r = np.sqrt(np.einsum("pk,pk->p", rij, rij))
    gw = rij * np.where(r > 0, dw / np.where(r > 0, r, 1.0), 0.0)[:, None]
    sigma = w0 + scatter_sum(i, w, n)
    div = -scatter_sum(i, V[j] * np.einsum("pk,pk->p", rij, gw), n)
    return sigma, div


def _pipeline(x: np.ndarray, h: float, kernel, V: np.ndarray,
              prev: Optional[Dict[str, Any]] = None, n_query: Optional[int] = None
              ) -> Dict[str, Any]:
    """One pass: pairs, kernel values, number density + divergence, each timed.

    ``prev``: the previous pass, whose buffers are reused as a time loop would.
    """
    n = len(x) if n_query is None else n_query
    t0, c0 = time.perf_counter(), time.process_time()
    pairs = build_pairs(x, n, kernel.support * h, reuse=None if prev is None else prev["pairs"])
    t1, c1 = time.perf_counter(), time.process_time()
    w, dw = pair_kernel(pairs, kernel, h, out=None if prev is None else (prev["w"], prev["dw"]))
    t2, c2 = time.perf_counter(), time.process_time()
    sigma, div = _sums(pairs, w, dw, x, V, n, float(kernel.w(0.0, h)))
    t3, c3 = time.perf_counter(), time.process_time()
    return {"pairs": pairs, "w": w, "dw": dw, "sigma": sigma, "div": div,
            "t_build": t1 - t0, "t_kernel": t2 - t1, "t_sum": t3 - t2,
            "c_build_sum": (c1 - c0) + (c3 - c2)}


def _status_bytes(field: str) -> int:
    """A memory field of /proc/self/status (``VmRSS``, ``VmHWM``) in bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise OSError(f"no {field} in /proc/self/status")


def _rss_child(n: int) -> Tuple[float, float]:
    """Resident-memory increase (bytes) of a cold build, and of build + kernel + sum.

    Runs alone in a fresh process because high-water marks only rise: ``VmHWM`` after each
    stage minus ``VmRSS`` before the build. (Not ``ru_maxrss``: Linux carries the parent's
    high-water mark into a forked and exec'ed child.)
    """
    x = square_lattice(n)
    kernel = get_kernel(KERNEL, 2)
    h = H_FACTOR
    before = _status_bytes("VmRSS")
    pairs = build_pairs(x, len(x), kernel.support * h)
    built = _status_bytes("VmHWM")
    w, dw = pair_kernel(pairs, kernel, h)
    sums = _sums(pairs, w, dw, x, np.ones(len(x)), len(x), float(kernel.w(0.0, h)))
    total = _status_bytes("VmHWM")
    del pairs, w, dw, sums
    return float(built - before), float(total - before)


def _rss_per_particle(n: int) -> Tuple[float, float]:
    """``_rss_child`` in a subprocess, per particle; NaN where that is not possible."""
    try:
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--rss-child", str(n)],
                             capture_output=True, text=True, check=True, timeout=600)
        built, total = (float(v) for v in out.stdout.split())
        m = len(square_lattice(n))
        return built / m, total / m
    except (OSError, subprocess.SubprocessError, ValueError):
        return float("nan"), float("nan")


def bench_one(n: int, comm: Optional[Any] = None, repeat: int = 3) -> Dict[str, Any]:
    """Benchmark row for ~n particles; ``comm`` is an mpi4py communicator or None (serial)."""
    if comm is not None and comm.Get_size() > 1:
        return bench_parallel(n, comm, repeat)
    x = square_lattice(n)
    kernel = get_kernel(KERNEL, 2)
    h = H_FACTOR * 1.0
    V = np.ones(len(x))
    res = _pipeline(x, h, kernel, V)  # cold: fresh memory
    best: Dict[str, float] = {"t_cold": res["t_build"]}
    for _ in range(max(repeat, 1)):
        res = _pipeline(x, h, kernel, V, prev=res)  # steady state: buffers reused
        for key in ("t_build", "t_kernel", "t_sum", "c_build_sum"):
            best[key] = min(best.get(key, np.inf), res[key])
    n_pairs = res["pairs"].n_pairs
    del res
    mem_build, mem_total = _rss_per_particle(n) if comm is None else (np.nan, np.nan)
    n = len(x)
    return {
        "n": n, "pairs": n_pairs, "pairs_per_particle": n_pairs / n, **best,
        "rate_build": n_pairs / best["t_build"] / 1e6,
        "rate_build_sum": n_pairs / (best["t_build"] + best["t_sum"]) / 1e6,
        "rate_build_sum_cpu": n_pairs / best["c_build_sum"] / 1e6,
        "mem_build": mem_build, "mem_total": mem_total,
    }


def bench_parallel(n: int, comm: Any, repeat: int = 3) -> Dict[str, Any]:
    """The same pipeline on this rank's RCB box, with its ghosts; times are the slowest rank's."""
    from mpi4py import MPI
    from cisph_par.parallel import Decomposition, build_halo
    from cisph_par.particles import Particles
    x_all = square_lattice(n)
    kernel = get_kernel(KERNEL, 2)
    h = H_FACTOR * 1.0
    lo, hi = x_all.min(axis=0) - 0.5, x_all.max(axis=0) + 0.5
    dec = Decomposition.from_points(x_all, comm.size, lo, hi, [False, False])
    mine = dec.owner(x_all) == comm.rank
    k = int(np.count_nonzero(mine))
    parts = Particles(2, {"x": x_all[mine], "v": np.zeros((k, 2)), "m": np.ones(k),
                          "rho": np.ones(k), "phase": np.zeros(k, np.int8),
                          "gid": np.flatnonzero(mine)})
    del x_all
    t_halo = np.inf
    for _ in range(max(repeat, 1)):
        comm.Barrier()
        t0 = time.perf_counter()
        build_halo(parts, dec, comm, kernel.support * h)
        t_halo = min(t_halo, comm.allreduce(time.perf_counter() - t0, MPI.MAX))
    V = np.ones(parts.n)
    res = _pipeline(parts.x, h, kernel, V, n_query=parts.n_owned)
    best: Dict[str, float] = {"t_cold": res["t_build"]}
    for _ in range(max(repeat, 1)):
        res = _pipeline(parts.x, h, kernel, V, prev=res, n_query=parts.n_owned)
        for key in ("t_build", "t_kernel", "t_sum", "c_build_sum"):
            best[key] = min(best.get(key, np.inf), res[key])
    best = {key: comm.allreduce(val, MPI.MAX) for key, val in best.items()}
    n_pairs = comm.allreduce(res["pairs"].n_pairs)
    per_rank = n_pairs / comm.size
    return {"n": n, "pairs": n_pairs, "pairs_per_particle": n_pairs / n, **best,
            "rate_build": per_rank / best["t_build"] / 1e6,
            "rate_build_sum": per_rank / (best["t_build"] + best["t_sum"]) / 1e6,
            "rate_build_sum_cpu": per_rank / best["c_build_sum"] / 1e6,
            "mem_build": np.nan, "mem_total": np.nan, "t_halo": t_halo, "ranks": comm.size}


def markdown_table(rows: List[Dict[str, Any]]) -> str:
    head = "| " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|" + "---:|" * len(COLUMNS)
    body = ["| " + " | ".join(fmt.format(r[key]) for key, _, fmt in COLUMNS) + " |"
            for r in rows]
    return "\n".join([head, rule] + body)


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 1e6],
                    help="approximate particle counts (square lattices)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per size (best kept)")
    ap.add_argument("--rss-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.rss_child is not None:
        print(*_rss_child(args.rss_child))
        return 0
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    rows = [bench_one(int(s), comm if comm.size > 1 else None, args.repeat) for s in args.sizes]
    if comm.rank:
        return 0
    if comm.size > 1:
        print(f"2D square lattice, {KERNEL}, h = {H_FACTOR} dx, {comm.size} ranks (RCB); times: "
              f"slowest rank, best of {args.repeat}; rates per rank")
        print("| particles | pairs | halo exchange [s] | build [s] | sum [s] | build+sum [Mpairs/s/rank] |")
        print("|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['n']:,} | {r['pairs']:,} | {r['t_halo']:.4f} | {r['t_build']:.4f} | "
                  f"{r['t_sum']:.4f} | {r['rate_build_sum']:.1f} |")
        return 0
    print(f"2D square lattice, {KERNEL}, h = {H_FACTOR} dx, serial; times: best of "
          f"{args.repeat}; memory: resident high-water mark (VmHWM) per particle")
    print(markdown_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
