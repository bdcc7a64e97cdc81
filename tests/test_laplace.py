"""Young–Laplace in the whole step: a static bubble keeps P_B - P_inf = S/R with the jump model."""
import math
from pathlib import Path

import numpy as np
import pytest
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


def radius(R):
    """Overrides for a bubble of radius ``R`` in equilibrium at t = 0 (the scene file's
    comment): the gas ring, the reference and ``c^2 = (20 + S/R) / rho_g``."""
    return (f"region.0.shape.r_inner={R}", f"region.1.shape.radius={R}", f"reference.R0={R}",
            f"reference.P_B0={20 + 1 / R}", f"phase.gas.c={math.sqrt((20 + 1 / R) / 100)}")


@pytest.mark.parametrize("model,extra", [("jump", ()), ("adami", ("solver.interface_row=seen",))])
def test_model_holds_the_laplace_pressure(model, extra):
    """R = 0.5 at dx 0.1 (5 spacings), 10:1, t in [3, 5], the scene's rings and settled gas:
    the theory is P_B - P_inf = S/R; measured jump 1.013 S/R with the scene's
    interface_row = "bulk", adami 0.999 with "seen"."""
    r = run(model, extra=extra)
    late = r[r[:, 0] > 3.0]
    assert abs(np.mean(late[:, 2]) - 1.0) < 0.03
    assert np.max(np.abs(r[:, 1] / r[0, 1] - 1)) < 0.01        # the bubble keeps its size


@pytest.mark.parametrize("R", [0.7, 1.0])
def test_jump_holds_the_laplace_pressure_at_other_radii(R):
    """Young-Laplace at other radii, dx 0.1: measured 1.0002 S/R at R = 0.7 and 1.008 at
    R = 1.0 (a liquid ring 0.5 thick). R = 0.35 (3.5 spacings) reads 1.049: too coarse."""
    r = run("jump", extra=radius(R))
    assert abs(r[0, 1] / R - 1) < 0.01                          # the scene is that bubble
    late = r[r[:, 0] > 3.0]
    assert abs(np.mean(late[:, 2]) - 1.0) < 0.03
    assert np.max(np.abs(r[:, 1] / r[0, 1] - 1)) < 0.01


def test_csf_runs():
    """The paper's CSF body force runs without a crash and pushes the right way (P_B > P_inf).
    Its value is not pinned: it holds well below S/R at this resolution (README's surface-tension
    section), a known deficit, not a target to freeze."""
    r = run("csf")
    late = r[r[:, 0] > 3.0]
    assert np.all(np.isfinite(r)) and r[-1, 0] >= 5.0
    assert np.mean(late[:, 2]) > 0
