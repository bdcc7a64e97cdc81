"""Young–Laplace study: a static bubble's P_B - P_inf against S/R, and its spurious velocities.

    python scripts/laplace_table.py [--dx 0.05] [--radii 0.25,0.5,1] [--ratios 10,1000]
                                    [--models jump,csf,adami] [--t-end 20] [--set key=value ...]
    python scripts/laplace_table.py --dim 3 [--dx 0.1] [--radii 0.5,0.75,1] ...

3D (``--dim 3``): `config/laplace_static_3d.toml`, a gas sphere in a liquid shell out to
`R + 0.5`, the jump `2 S/R`, and the table's column `(P_B - P_inf) R / (2 S)`; the rest as in 2D.

For each radius, density ratio and surface-tension model it builds `config/laplace_static.toml`
with the bubble of radius R in a liquid ring out to R + 1, the gas at the Young–Laplace
pressure `P_B0 = P_inf + S/R` (`c^2 = P_B0 / rho_g`), settles the gas for `max(4, 8 R/c)`
before `t = 0` (the scene's `[time] settle`), runs it serially to `t_end`, and prints
`(P_B - P_inf) R / S` averaged over the second half of the run, the bubble's radius change, and the
largest liquid speed over `sqrt(S / (rho_L R))` at the end and over the second half (the issue's
bound is 1e-2 after the start-up transient). The default `t_end = 20`: the transient is the
liquid's capillary waves of the packing's modes 6-12, whose viscous decay time
`R^2 / (2 nu n^2)` is 3.5-14 at `R = 1`; at 1000:1, `R = 1`, the largest speed over each two time
units reads 1.6e-2, 1.3e-2, 1.3e-2, 1.0e-2, 0.91e-2, 0.92e-2, 0.78e-2 from t = 0 to 14.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import math
import time

import numpy as np
from mpi4py import MPI

from cisph_par import GAS, LIQUID, config
from cisph_par.diagnostics import radius_from_area
from cisph_par.errors import UnstableRun
from cisph_par.integrator import Simulation


SCENES = {2: "config/laplace_static.toml", 3: "config/laplace_static_3d.toml"}
THICKNESS = {2: 1.0, 3: 0.5}      # the liquid ring's (shell's) thickness


def overrides(R: float, ratio: float, model: str, dx: float, t_end: float, dim: int = 2) -> list:
    rho_l, sigma, p_inf = 1000.0, 1.0, 20.0
    rho_g = rho_l / ratio
    pb0 = p_inf + (dim - 1) * sigma / R
    r_out = R + THICKNESS[dim]
    half = r_out + 0.5
    lo, up = ",".join([str(-half)] * dim), ",".join([str(half)] * dim)
    return [f"scene.dx={dx}", f"surface_tension.model={model}",
            f"domain.lower=[{lo}]", f"domain.upper=[{up}]",
            f"region.0.shape.r_inner={R}", f"region.0.shape.r_outer={r_out}",
            f"region.1.shape.radius={R}", f"phase.gas.rho={rho_g}",
            f"phase.gas.c={math.sqrt(pb0 / rho_g)}", f"reference.R0={R}",
            f"reference.R_inf={r_out}", f"reference.P_B0={pb0}",
            f"time.t_end={t_end}",
            # the gas settles for 8 acoustic times R/c (at least the scene's 4): at R = 1, 10:1
            # (R/c = 2.2) a 4-unit settling left the gas rings unsettled (0.951 S/R, 4e-2)
            f"time.settle={max(4.0, 8.0 * R / math.sqrt(pb0 / rho_g))}"]


def run_one(R, ratio, model, dx, t_end, extra, dim: int = 2) -> dict:
    cfg = config.load(SCENES[dim], overrides(R, ratio, model, dx, t_end, dim) + extra)
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    t0 = time.perf_counter()
    rows = []
    while sim.t < t_end * (1 - 1e-12):
        sim.step()
        n = sim.parts.n_owned
        ph = sim.parts.phase[:n]
        gas = ph == GAS
        area = float(np.sum(sim.parts.m[:n][gas] / sim.parts.rho[:n][gas]))
        Rb = radius_from_area(cfg.reference.model, area, cfg.domain)
        vl = float(np.sqrt(np.max(np.sum(sim.parts.v[:n][ph == LIQUID] ** 2, axis=1))))
        jump = float(np.mean(sim.parts.p[:n][gas])) - 20.0
        rows.append((sim.t, Rb, jump * Rb / (dim - 1), vl))
    r = np.array(rows)
    late = r[r[:, 0] >= 0.5 * t_end]
    return {"R": R, "ratio": ratio, "model": model, "steps": len(r),
            "yl": float(np.mean(late[:, 2])), "yl_spread": float(np.std(late[:, 2])),
            "dR": float(r[-1, 1] / r[0, 1] - 1), "u_spur": float(late[-1, 3] / math.sqrt(1.0 / (1000.0 * R))),
            "u_spur_max_late": float(np.max(late[:, 3]) / math.sqrt(1.0 / (1000.0 * R))),
            "wall": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dx", type=float, default=0.05)
    ap.add_argument("--radii", default="0.25,0.5,1")
    ap.add_argument("--ratios", default="10,1000")
    ap.add_argument("--models", default="jump")
    ap.add_argument("--t-end", type=float, default=20.0)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3))
    a = ap.parse_args()
    yl = "(P_B-P_inf) R/S" if a.dim == 2 else "(P_B-P_inf) R/(2S)"
    print(f"| model | ratio | R | R/dx | {yl} | spread | dR/R | u_spur end | u_spur max (2nd half) | steps | wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for model in a.models.split(","):
        for ratio in (float(x) for x in a.ratios.split(",")):
            for R in (float(x) for x in a.radii.split(",")):
                try:
                    s = run_one(R, ratio, model, a.dx, a.t_end, a.set, a.dim)
                except UnstableRun as exc:     # a row of the table, not the end of the study
                    print(f"| {model} | {ratio:g} | {R:g} | {R / a.dx:g} | unstable: {exc} |",
                          flush=True)
                    continue
                print(f"| {model} | {ratio:g} | {R:g} | {R / a.dx:g} | {s['yl']:.4f} | {s['yl_spread']:.4f} "
                      f"| {s['dR']:+.2e} | {s['u_spur']:.2e} | {s['u_spur_max_late']:.2e} | {s['steps']} "
                      f"| {s['wall']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
