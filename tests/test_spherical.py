"""3D physics, coarse (dx 0.1, R0/dx = 5): Young–Laplace of a gas sphere (``2 S/R``) and the
forced spherical bubble against the finite-shell Rayleigh–Plesset equation (eq. 8).

The validated resolution is dx 0.05 (docs/validation.md, section 23); at dx 0.1 the kernel's
radius is half the bubble's, so the tolerances here are what this resolution has earned, wide
enough for it and narrow enough that a 2D curvature (``S/R``), a missing jump or a liquid that
does not hold its shell fails them.
"""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, config, rp
from cisph_par.diagnostics import radius_from_area
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent


def run(scene: str, t_end: float, sets=()) -> np.ndarray:
    """Rows ``(t, R, P_B)``: ``R`` from the gas volume, ``P_B`` the mean gas pressure."""
    cfg = config.load(ROOT / "config" / scene, ("scene.dx=0.1", "time.settle=2.0") + sets)
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    rows = []
    while sim.t < t_end - 1e-9:
        sim.step()
        n = sim.parts.n_owned
        gas = sim.parts.phase[:n] == GAS
        vol = float(np.sum(sim.parts.m[:n][gas] / sim.parts.rho[:n][gas]))
        rows.append((sim.t, radius_from_area(cfg.reference.model, vol, cfg.domain),
                     float(np.mean(sim.parts.p[:n][gas]))))
    return np.array(rows)


def test_gas_sphere_holds_the_young_laplace_pressure():
    """A static gas sphere R = 0.5 in a liquid shell to 1.0, 10:1: ``P_B - P_inf = 2 S / R``
    (twice the 2D jump) over t in [2, 4], and the bubble keeps its size. Measured: 1.016 of
    ``2 S/R`` (2D at this dx: 1.013), the radius within 0.18%."""
    r = run("laplace_static_3d.toml", 4.0)
    late = r[r[:, 0] > 2.0]
    jump = (late[:, 2] - 20.0) * late[:, 1] / 2.0          # (P_B - P_inf) R / (2 S), S = 1
    assert abs(np.mean(jump) - 1.0) < 0.03
    assert np.max(np.abs(r[:, 1] / r[0, 1] - 1.0)) < 0.004


@pytest.fixture(scope="module")
def forced():
    cfg = config.load(ROOT / "config" / "spherical_rp_10.toml", ())
    t_end = 7.0
    ref = rp.solve(rp.problem_from_config(cfg), t_end)
    return run("spherical_rp_10.toml", t_end), ref


def _depth(r: np.ndarray) -> float:
    """``R(0) - R_min`` over the run."""
    return float(r[0, 1] - np.min(r[:, 1]))


def test_spherical_bubble_is_compressed_as_rayleigh_plesset_says(forced):
    """The forcing's first half period compresses the bubble to its first minimum: its time
    within 3% and its depth ``R(0) - R_min`` within 8% of eq. 8's (measured: +0.8%, -2.8%;
    the gas law ``P_B R^3`` held within 0.17%)."""
    r, ref = forced
    t_ref, R_ref = ref.t, ref.R
    k, kr = int(np.argmin(r[:, 1])), int(np.argmin(R_ref))
    assert 0.5 < t_ref[kr] < 6.5                         # the reference's minimum is inside
    assert abs(r[k, 0] / t_ref[kr] - 1.0) < 0.03
    assert abs((r[0, 1] - r[k, 1]) / (R_ref[0] - R_ref[kr]) - 1.0) < 0.08
    # the gas follows its isothermal law through it: P_B R^3 is constant
    pr3 = r[:, 2] * r[:, 1] ** 3
    assert np.max(np.abs(pr3 / pr3[0] - 1.0)) < 0.005


def test_the_compression_does_not_depend_on_the_step(forced):
    """The same first minimum at half the step (``time.dt_max = 0.03``, twice the steps): its
    depth within 2% of the run at its own step. Why: the projection removes the divergence
    ``u^n`` carries over ``solver.divergence_time``, not at every step; removed at every step
    (``divergence_time = 0``) it took 10% of the depth here, and half of it at ten times the
    steps (docs/validation.md, section 23.4). Measured: 0.2%."""
    r, _ = forced
    half = run("spherical_rp_10.toml", 6.0, ("time.dt_max=0.03",))
    assert abs(_depth(half) / _depth(r[r[:, 0] <= 6.0]) - 1.0) < 0.02
