"""The work each force does on each phase of a scene, against its kinetic energy.

Runs the scene on one rank and prints, every ``--every`` time units, the kinetic energy and
the cumulative work ``sum_steps dt sum_a m_a v_a . a_a`` of every explicit acceleration
(gravity, viscosity, ...) and of the pressure, split by phase (``/L`` liquid, ``/G`` gas).
``v_a`` is the velocity at the step's start, so the sums are first-order estimates; their
total follows the kinetic energy to that order. A force whose work grows where the physics
has none (the pressure in a closed, incompressible liquid, for one) is where a method
injects energy (docs/validation.md, section 22).

    python scripts/energy_budget.py config/rising_bubble_tc1.toml scene.dx=0.05 time.t_end=0.6
"""
from __future__ import annotations

import argparse

import numpy as np
from mpi4py import MPI

import cisph_par.integrator as integrator
from cisph_par import GAS, LIQUID, config


def _recorders(sim, rec: dict) -> None:
    """Wrap every model's ``accel`` so that its last result lands in ``rec``."""
    for model in sim.hooks["accel"]:
        def wrapped(s, st, f=model.accel, name=model.name):
            out = f(s, st)
            rec[name] = np.array(out)
            return out
        model.accel = wrapped


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("overrides", nargs="*", help="KEY=VALUE, as run --set")
    ap.add_argument("--every", type=float, default=0.05)
    args = ap.parse_args()
    cfg = config.load(args.scene, tuple(args.overrides))
    rec: dict = {}
    plain = integrator.pressure_accel

    def pressure(*a, **k):
        out = plain(*a, **k)
        rec["pressure"] = out.copy()
        return out
    integrator.pressure_accel = pressure      # the step looks it up in its module
    sim = integrator.Simulation(cfg, MPI.COMM_SELF, [])
    _recorders(sim, rec)
    work: dict = {}
    next_out = args.every
    while sim.t < cfg.time.t_end - 1e-12:
        p, n = sim.parts, sim.parts.n_owned
        v0, m, ph = p.v[:n].copy(), p.m[:n], p.phase[:n]
        sim.t_stop = min(next_out, cfg.time.t_end)
        dt = sim.step().dt
        for name, a in rec.items():
            for code, tag in ((LIQUID, "L"), (GAS, "G")):
                sel = ph == code
                key = f"{name}/{tag}"
                work[key] = work.get(key, 0.0) + dt * float(np.sum(m[sel, None] * v0[sel]
                                                                   * a[sel]))
        if sim.t >= next_out - 1e-12:
            ke = 0.5 * float(np.sum(p.m[:n] * np.sum(p.v[:n] ** 2, axis=1) * (ph != 2)))
            cols = " ".join(f"{k} {v:+.4g}" for k, v in sorted(work.items()))
            print(f"t {sim.t:.4g}  kinetic {ke:.4g}  work: {cols}", flush=True)
            next_out += args.every


if __name__ == "__main__":
    main()
