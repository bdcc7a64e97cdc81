"""The liquid's area and the surge front are rank-count independent: one disturbed scene on N
ranks and on 1."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import LIQUID, config
from cisph_par.diagnostics import liquid_area, measure
from cisph_par.integrator import Simulation

ONE_VS_N = pytest.mark.skipif(MPI.COMM_WORLD.size < 2, reason="compares COMM_WORLD with "
                              "COMM_SELF, the same run on 1 rank: needs mpirun -n 2 or more")

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD


def disturbed(scene: str, comm) -> dict:
    """The scene at dx 0.1 with 0.2 dx of noise on every liquid particle, by global id, so
    every rank count sees the same positions; the area and the front."""
    cfg = config.load(ROOT / "config" / f"{scene}.toml", ("scene.dx=0.1", "time.settle=0"))
    sim = Simulation(cfg, comm, [])
    p, n = sim.parts, sim.parts.n_owned
    noise = np.random.default_rng(11).normal(scale=0.2 * sim.dx, size=(comm.allreduce(n), 2))
    p.x[:n] += noise[p.gid[:n]] * (p.phase[:n] == LIQUID)[:, None]
    sim.rebuild()
    out = measure(sim, names=("front",))
    out["area"] = liquid_area(sim)
    return out


@pytest.mark.parametrize("scene", ["circular_rp_10", "planar_rp_1000"])
@ONE_VS_N
def test_liquid_area_and_front_match_one_rank(scene):
    one, many = disturbed(scene, MPI.COMM_SELF), disturbed(scene, COMM)
    assert one["area"] > 0
    # the ranks' sample points tile the grid; only the order of the sums differs
    assert many["area"] == pytest.approx(one["area"], rel=1e-12)
    assert many["front_x"] == one["front_x"] and many["front_height"] == one["front_height"]


@ONE_VS_N
def test_body_shape_matches_one_rank():
    """The rising bubble's centroid, speed, circularity and deformation (outline.body_outline
    over the ranks' tiles) on N ranks and on 1, the liquid disturbed by global id."""
    def shape(comm) -> dict:
        cfg = config.load(ROOT / "config" / "rising_bubble_tc1.toml",
                          ("scene.dx=0.05", "time.settle=0"))
        sim = Simulation(cfg, comm, [])
        p, n = sim.parts, sim.parts.n_owned
        noise = np.random.default_rng(5).normal(scale=0.2 * sim.dx,
                                                size=(comm.allreduce(n), 2))
        p.x[:n] += noise[p.gid[:n]] * (p.phase[:n] != 2)[:, None]
        sim.rebuild()
        return measure(sim, names=("rising",))
    one, many = shape(MPI.COMM_SELF), shape(COMM)
    assert 0.9 < one["circularity"] < 1.0
    for key, value in one.items():
        assert many[key] == pytest.approx(value, rel=1e-11, abs=1e-14), key
