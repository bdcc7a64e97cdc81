"""Ring-down of the planar bubble: the measured period against the linear theory.

    python scripts/ringdown.py RUN_DIR [RUN_DIR ...]

For each finished run of a `planar_ringdown_*` scene (constant P_inf, P_B(0) != P_inf), prints the
oscillation frequency of R measured from upward crossings of its mean over whole periods, and
compares it with
  - eq. 21 linearised about the equilibrium radius R_eq = R0 P_B0 / P_inf (a massless gas),
  - the gas-inertia frequency (x tan x = mu, docs/method.md), which the run should follow since it
    carries the gas's mass,
  - the same measurement on the nonlinear RP solution (amplitude effects).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import math
import sys
from pathlib import Path

import numpy as np

from cisph_par import config, rp
from cisph_par.analysis import crossing_frequency
from cisph_par.validate import read_series


def report(run_dir: Path) -> dict:
    cfg = config.load(run_dir / "scene.toml")
    s = read_series(run_dir / "series.csv")
    prob = rp.problem_from_config(cfg)
    gas = cfg.phases["gas"]
    p_inf = cfg.ambient.p0
    H = prob.R_inf0 - prob.R0
    R_eq = prob.R0 * prob.P_B0 / p_inf
    f21 = math.sqrt(p_inf / (prob.rho_L * H * R_eq)) / (2 * math.pi)
    f_gas = rp.planar_gas_inertia_frequency(R_eq, H, prob.rho_L, p_inf / gas.c ** 2, gas.c)
    t, R = s["t"], s["R"]
    f_run, n_run = crossing_frequency(t, R - np.mean(R))
    ref = rp.solve(prob, float(t[-1]))
    f_rp, _ = crossing_frequency(ref.t, ref.R - np.mean(ref.R))
    return {"run": str(run_dir), "periods": n_run, "f_run": f_run, "f_eq21": f21,
            "f_gas": f_gas, "f_rp": f_rp}


def main(argv: list) -> int:
    print("| run | periods | f_run | f eq. 21 (R_eq) | run/eq.21 - 1 | f gas inertia | "
          "run/gas - 1 | f RP (nonlinear) | run/RP - 1 |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for d in argv:
        r = report(Path(d))
        print(f"| {Path(d).name} | {r['periods']} | {r['f_run']:.6f} | {r['f_eq21']:.6f} | "
              f"{r['f_run'] / r['f_eq21'] - 1:+.4f} | {r['f_gas']:.6f} | "
              f"{r['f_run'] / r['f_gas'] - 1:+.4f} | {r['f_rp']:.6f} | {r['f_run'] / r['f_rp'] - 1:+.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
