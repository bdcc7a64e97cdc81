"""Walls for the liquid across ranks: the tank of config/hydrostatic_tank.toml stepped on
COMM_WORLD to t = 0.5, against the same run on one rank (COMM_SELF, on every rank), compared
particle by particle through the global id. The wall rows reach across the ranks' boundary
(a wall particle's liquid neighbours may be another rank's), so this is where a wrong halo
or row numbering would show."""
from pathlib import Path

import numpy as np
from mpi4py import MPI

from cisph_par import LIQUID, config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD
T_END = 0.5
# The PPE is solved to rtol 1e-8 on different partitions. A pressure difference of 1e-8 of
# rho g H across a spacing changes a step's velocity by dt 1e-8 rho g H / (rho dx) = 2.8e-8 m/s
# (dt = 0.029), and a position by at most T_END times that.
TOL_P = 1e-6        # of rho g H
TOL_V = 3e-8
TOL_X = T_END * TOL_V


def run(comm) -> dict:
    cfg = config.load(ROOT / "config" / "hydrostatic_tank.toml", ("time.t_end=0.5",))
    sim = Simulation(cfg, comm, [])
    sim.t_stop = T_END
    while sim.t < T_END - 1e-12:
        sim.step()
    p, n = sim.parts, sim.parts.n_owned
    liq = p.phase[:n] == LIQUID
    gid = np.concatenate(comm.allgather(p.gid[:n][liq]))
    order = np.argsort(gid)
    pick = lambda a: np.concatenate(comm.allgather(a[:n][liq]))[order]  # noqa: E731
    return {"gid": gid[order], "x": pick(p.x), "v": pick(p.v), "p": pick(p.p)}


def test_tank_is_the_same_on_every_rank_count():
    many = run(COMM)
    one = run(MPI.COMM_SELF)
    assert np.array_equal(many["gid"], one["gid"])
    scale = 1000.0 * 9.81 * 1.0
    assert np.max(np.abs(many["p"] - one["p"])) < TOL_P * scale
    assert np.max(np.abs(many["x"] - one["x"])) < TOL_X
    assert np.max(np.abs(many["v"] - one["v"])) < TOL_V
