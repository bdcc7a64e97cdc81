"""Young–Laplace in the whole step: a static bubble keeps P_B - P_inf = S/R with the jump model."""
from pathlib import Path

import numpy as np
from mpi4py import MPI

from cisph_par import GAS, config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent


def run(model, t_end=5.0):
    cfg = config.load(ROOT / "config" / "laplace_static.toml",
                      ("scene.dx=0.1", f"surface_tension.model={model}", "time.t_end=100"))
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    rows = []
    while sim.t < t_end:
        sim.step()
        n = sim.parts.n_owned
        gas = sim.parts.phase[:n] == GAS
        vol = sim.parts.m[:n][gas] / sim.parts.rho[:n][gas]
        R = np.sqrt(vol.sum() / np.pi)
        rows.append((sim.t, R, (sim.parts.p[:n][gas].mean() - 20.0) * R))   # (P_B - P_inf)/(S/R)
    return np.array(rows)


def test_jump_model_holds_the_laplace_pressure():
    r = run("jump")
    late = r[r[:, 0] > 3.0]
    assert abs(np.mean(late[:, 2]) - 1.0) < 0.06
    assert np.max(np.abs(r[:, 1] / r[0, 1] - 1)) < 0.01        # the bubble keeps its size


def test_body_force_models_run():
    for model in ("csf", "adami"):
        r = run(model, t_end=1.0)
        assert np.all(np.isfinite(r))
