#!/usr/bin/env python3
"""Benchmark: neighbour build, kernel values and one SPH sum on 2D square lattices.

    PYTHONPATH=src python3 scripts/bench_neighbors.py [--sizes 1e4 1e5 1e6] [--repeat 3]

Per size: a square lattice of n particles (dx = 1), h = 1.3 dx, Wendland C2 (rc = 2.6 dx),
all particles owned (no ghosts). Times are the best of ``--repeat`` runs (wall clock,
``time.perf_counter``) in steady state: each run reuses the previous run's pair and kernel
buffers (``build_pairs(reuse=...)``, ``pair_kernel(out=...)``) as a time loop does; "cold"
is the first build, into fresh memory. The CPU-time rate uses ``time.process_time``, which a machine
shared with other jobs inflates less); the sum is number density + divergence of ``u = x``. Memory is the
``tracemalloc`` peak (numpy registers its buffers with tracemalloc) during a separate,
untimed cold run, minus what was allocated before (the positions), divided by n:
"build" = ``build_pairs`` alone, "total" = build + ``pair_kernel`` + the sum with all
results alive. It counts allocated bytes, including the 5% slack of the pair buffers that
stays untouched (not resident) until the pair count grows. "peak RSS" is the resident
high-water mark of a cold pipeline in a fresh child process, above its resident size
before (``ru_maxrss`` - ``/proc/self/statm``), divided by n.

Extension point: ``bench_one(n, comm)`` returns one row (a dict); ``COLUMNS`` lists the
printed columns. Parallel variants (2 ranks, halo exchange) add keys to the row and columns
to ``COLUMNS``; with ``comm=None`` it runs serially.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"))

from cisph_par import operators as op  # noqa: E402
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
    ("mem_build", "peak build [B/particle]", "{:.0f}"),
    ("mem_total", "peak total [B/particle]", "{:.0f}"),
    ("rss_total", "peak RSS total [B/particle]", "{:.0f}"),
]


def square_lattice(n: int, dx: float = 1.0) -> np.ndarray:
    """About n particles on a square lattice of spacing dx, shape (side^2, 2)."""
    side = max(int(round(np.sqrt(n))), 1)
    g = np.arange(side) * dx
    return np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)


def _pipeline(x: np.ndarray, h: float, kernel, V: np.ndarray,
              prev: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """One pass: pairs, kernel values, number density + divergence, each timed.

    ``prev``: the previous pass, whose buffers are reused as a time loop would.
    """
    n = len(x)
    t0, c0 = time.perf_counter(), time.process_time()
    pairs = build_pairs(x, n, kernel.support * h, reuse=None if prev is None else prev["pairs"])
    t1, c1 = time.perf_counter(), time.process_time()
    w, dw = pair_kernel(pairs, kernel, h, out=None if prev is None else (prev["w"], prev["dw"]))
    t2, c2 = time.perf_counter(), time.process_time()
    sigma = op.number_density(pairs, w, n, float(kernel.w(0.0, h)))
    div = op.divergence(pairs, dw, x, V, n)
    t3, c3 = time.perf_counter(), time.process_time()
    return {"pairs": pairs, "w": w, "dw": dw, "sigma": sigma, "div": div,
            "t_build": t1 - t0, "t_kernel": t2 - t1, "t_sum": t3 - t2,
            "c_build_sum": (c1 - c0) + (c3 - c2)}


def _peak_bytes(fn: Callable[[], Any]) -> Tuple[float, Any]:
    """tracemalloc peak of fn() above the memory traced before it, and fn's result."""
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    result = fn()
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return peak, result


def _rss_child(n: int) -> float:
    """Resident-memory increase (bytes) of one cold pipeline, in a fresh process.

    High-water marks only rise, so this runs alone in a child: ``ru_maxrss`` after the
    pipeline minus the resident size (``/proc/self/statm``) before it.
    """
    x = square_lattice(n)
    kernel = get_kernel(KERNEL, 2)
    V = np.ones(len(x))
    with open("/proc/self/statm") as f:
        before = int(f.read().split()[1]) * resource.getpagesize()
    keep = _pipeline(x, H_FACTOR, kernel, V)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    del keep
    return float(peak - before)


def _rss_per_particle(n: int) -> float:
    """Run ``_rss_child`` in a subprocess; NaN where that is not possible."""
    try:
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--rss-child", str(n)],
                             capture_output=True, text=True, check=True, timeout=600)
        return float(out.stdout.strip()) / len(square_lattice(n))
    except (OSError, subprocess.SubprocessError, ValueError):
        return float("nan")


def bench_one(n: int, comm: Optional[Any] = None, repeat: int = 3) -> Dict[str, Any]:
    """Benchmark row for ~n particles; ``comm`` is an mpi4py communicator or None (serial)."""
    if comm is not None and comm.Get_size() > 1:
        raise NotImplementedError("parallel columns are not implemented yet")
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
    mem_build, _ = _peak_bytes(lambda: build_pairs(x, len(x), kernel.support * h))
    mem_total, _ = _peak_bytes(lambda: _pipeline(x, h, kernel, V))
    n = len(x)
    return {
        "n": n, "pairs": n_pairs, "pairs_per_particle": n_pairs / n, **best,
        "rate_build": n_pairs / best["t_build"] / 1e6,
        "rate_build_sum": n_pairs / (best["t_build"] + best["t_sum"]) / 1e6,
        "rate_build_sum_cpu": n_pairs / best["c_build_sum"] / 1e6,
        "mem_build": mem_build / n, "mem_total": mem_total / n,
        "rss_total": _rss_per_particle(n) if comm is None else float("nan"),
    }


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
        print(_rss_child(args.rss_child))
        return 0
    rows = [bench_one(int(s), None, args.repeat) for s in args.sizes]
    print(f"2D square lattice, {KERNEL}, h = {H_FACTOR} dx, serial; times: best of "
          f"{args.repeat}; memory: tracemalloc peak per particle")
    print(markdown_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
