"""3D across ranks: the spherical bubble of config/spherical_rp_10.toml (coarse, no settling)
stepped on COMM_WORLD, against the same run on one rank (COMM_SELF, on every rank), compared
particle by particle through the global id: both phases, the gas's explicit update and the
liquid's PPE, the 3D decomposition and halo, and the 3D surface tension."""
from pathlib import Path

import numpy as np
from mpi4py import MPI

from cisph_par import config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD
STEPS = 12
# dt_max below the acoustic limit (0.08): a fixed step, so the runs' clocks agree exactly (the
# limit follows the largest speed, which the ranks' round-off moves in its last digits)
SETS = ("scene.dx=0.125", "time.settle=0", "ambient.amplitude=4.0", "ambient.period=2.0",
        "time.dt_max=0.05")
# The PPE is solved to rtol 1e-8 on different partitions; the summation order of every pair sum
# differs too (round-off, 1e-16 relative). A pressure difference of 1e-8 of P_B0 = 24 across a
# spacing changes a step's velocity by dt 1e-8 24 / (rho_L dx) ~ 1e-10 (dt = 0.05).
TOL_P = 1e-6        # of P_B0
TOL_V = 1e-8
TOL_X = 1e-9


def run(comm) -> dict:
    cfg = config.load(ROOT / "config" / "spherical_rp_10.toml", SETS)
    sim = Simulation(cfg, comm, [])
    for _ in range(STEPS):
        sim.step()
    p, n = sim.parts, sim.parts.n_owned
    gid = np.concatenate(comm.allgather(p.gid[:n]))
    order = np.argsort(gid)
    pick = lambda a: np.concatenate(comm.allgather(a[:n]))[order]  # noqa: E731
    return {"gid": gid[order], "x": pick(p.x), "v": pick(p.v), "p": pick(p.p), "t": sim.t}


def test_sphere_is_the_same_on_every_rank_count():
    many = run(COMM)
    one = run(MPI.COMM_SELF)
    assert np.array_equal(many["gid"], one["gid"]) and many["t"] == one["t"]
    # the forcing moved the bubble: the comparison is not of a state at rest
    assert np.max(np.abs(one["v"])) > 1e3 * TOL_V
    assert np.max(np.abs(many["p"] - one["p"])) < TOL_P * 24.0
    assert np.max(np.abs(many["x"] - one["x"])) < TOL_X
    assert np.max(np.abs(many["v"] - one["v"])) < TOL_V
