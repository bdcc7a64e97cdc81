"""Young–Laplace in the whole step: a static bubble keeps P_B - P_inf = S/R with the jump model."""
from pathlib import Path

import numpy as np
from mpi4py import MPI

from cisph_par import GAS, config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent


def run(model, t_end=5.0, extra=()):
    cfg = config.load(ROOT / "config" / "laplace_static.toml",
                      ("scene.dx=0.1", f"surface_tension.model={model}", "time.t_end=100") + extra)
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


import pytest


@pytest.mark.parametrize("model,extra", [("jump", ()), ("adami", ("solver.interface_row=seen",))])
def test_model_holds_the_laplace_pressure(model, extra):
    """R = 0.5 at dx 0.1 (5 spacings), 10:1, t in [3, 5], the scene's rings and settled gas:
    jump 1.013 S/R with the scene's interface_row = "bulk"; adami 0.999 with "seen" (0.959
    with "bulk", whose band values are made for the jump). On the lattice-filled circle they
    read 0.981 and 0.977; at dx 0.05 adami reads 0.83 (README)."""
    r = run(model, extra=extra)
    late = r[r[:, 0] > 3.0]
    assert abs(np.mean(late[:, 2]) - 1.0) < 0.03
    assert np.max(np.abs(r[:, 1] / r[0, 1] - 1)) < 0.01        # the bubble keeps its size


def test_csf_runs_and_its_deficit_is_known():
    """The paper's CSF body force at 10:1 holds only 0.51 S/R here (0.81 with the penalty
    boundary, on the lattice-filled circle): the README's surface-tension section. This pins
    the behaviour, not a target."""
    r = run("csf")
    late = r[r[:, 0] > 3.0]
    assert np.all(np.isfinite(r)) and 0.4 < np.mean(late[:, 2]) < 0.7
