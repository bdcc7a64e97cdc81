"""The whole step is rank-count independent: N ranks against 1 rank, by gid."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import config
from cisph_par.diagnostics import measure
from cisph_par.integrator import Simulation

ONE_VS_N = pytest.mark.skipif(MPI.COMM_WORLD.size < 2, reason="compares COMM_WORLD with "
                              "COMM_SELF, the same run on 1 rank: needs mpirun -n 2 or more")


ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD


def run(comm, substeps: int, t_end: float = 1.45):
    """The planar bubble to ``t_end`` (200 single-rate steps; beyond a few time units the
    gas's particle motion amplifies round-off by a factor 10 per time unit, on any count)."""
    cfg = config.load(ROOT / "config" / "planar_rp_1000.toml",
                      ("scene.dx=0.1", "solver.rtol=1e-12", f"time.substeps={substeps}"))
    sim = Simulation(cfg, comm, [])
    sim.t_stop = t_end
    series = []
    while sim.t < t_end - 1e-12:
        sim.step()
        if len(series) < 10 or sim.t >= series[-1][0] + 0.15:
            d = measure(sim)
            series.append([sim.t, d["R"], d["P_B"], d["kinetic_energy"]])
    n = sim.parts.n_owned
    gid = np.concatenate(comm.allgather(sim.parts.gid[:n]))
    x = np.concatenate(comm.allgather(sim.parts.x[:n]))
    p = np.concatenate(comm.allgather(sim.parts.p[:n]))
    o = np.argsort(gid)
    return np.array(series), gid[o], x[o], p[o]


@pytest.mark.parametrize("substeps", [1, 64])
@ONE_VS_N
def test_series_and_particles_match_one_rank(substeps):
    s1, g1, x1, p1 = run(MPI.COMM_SELF, substeps)
    sn, gn, xn, pn = run(COMM, substeps)
    assert len(s1) == len(sn) >= 7
    assert np.array_equal(g1, gn)
    rel = np.abs(sn - s1) / np.maximum(np.abs(s1), 1e-30)
    rel[:, 3] = np.abs(sn[:, 3] - s1[:, 3]) / np.max(np.abs(s1[:, 3]))
    assert np.max(rel) < 1e-8, np.max(rel, axis=0)
    assert np.max(np.abs(xn - x1)) < 1e-9
    assert np.max(np.abs(pn - p1)) / np.max(np.abs(p1)) < 1e-8


@pytest.mark.parametrize("extra", [(), ("shifting.coeff=0.1",)])
@ONE_VS_N
def test_surface_tension_step_matches_one_rank(extra):
    """The jump model's curvature (and shifting's normals) pass exchange halos: the same
    particles on N ranks as on 1. The scene settles its gas first (4 time units, the masses
    recalibrated every step), which must be rank-count independent too: its damping once
    left the ghosts' velocities undamped, 2e-5 off after the settling."""
    def final(comm):
        cfg = config.load(ROOT / "config" / "laplace_static.toml",
                          ("scene.dx=0.1", "solver.rtol=1e-12") + extra)
        sim = Simulation(cfg, comm, [])
        for _ in range(30):
            sim.step()
        n = sim.parts.n_owned
        gid = np.concatenate(comm.allgather(sim.parts.gid[:n]))
        x = np.concatenate(comm.allgather(sim.parts.x[:n]))
        p = np.concatenate(comm.allgather(sim.parts.p[:n]))
        o = np.argsort(gid)
        return gid[o], x[o], p[o]
    g1, x1, p1 = final(MPI.COMM_SELF)
    gn, xn, pn = final(COMM)
    assert np.array_equal(g1, gn)
    assert np.max(np.abs(xn - x1)) < 1e-9
    assert np.max(np.abs(pn - p1)) / np.max(np.abs(p1)) < 1e-8
