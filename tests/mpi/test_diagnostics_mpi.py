"""mixing and roughness are rank-count independent: one disturbed scene on N ranks and on 1."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, WALL, config
from cisph_par.diagnostics import measure
from cisph_par.integrator import Simulation

ONE_VS_N = pytest.mark.skipif(MPI.COMM_WORLD.size < 2, reason="compares COMM_WORLD with "
                              "COMM_SELF, the same run on 1 rank: needs mpirun -n 2 or more")


ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD


def disturbed(scene: str, comm) -> dict:
    """The scene at dx 0.1 with 0.1 dx of noise on every fluid particle and every 37th gas
    particle moved deep into the liquid, all by global id, so every rank count sees the same."""
    # no settling: the measure is compared on the same positions, bit for bit
    cfg = config.load(ROOT / "config" / f"{scene}.toml", ("scene.dx=0.1", "time.settle=0"))
    sim = Simulation(cfg, comm, [])
    p, n = sim.parts, sim.parts.n_owned
    total = comm.allreduce(n)
    noise = np.random.default_rng(7).normal(scale=0.1 * sim.dx, size=(total, 2))
    gid = p.gid[:n]
    p.x[:n] += noise[gid] * (p.phase[:n] != WALL)[:, None]
    deep = (p.phase[:n] == GAS) & (gid % 37 == 0)
    k = gid[deep].astype(float)
    if cfg.reference.model == "rp_circular":       # spread round r = 1 by the golden angle
        p.x[:n][deep] = 1.013 * np.stack([np.cos(2.39996 * k), np.sin(2.39996 * k)], axis=1)
    else:                                          # spread over the liquid slab 2.5 < y < 6
        p.x[:n][deep] = np.stack([(0.618034 * k) % 1.0, 3.0 + 2.5 * k / total], axis=1)
    sim.rebuild()
    return measure(sim)


@pytest.mark.parametrize("scene", ["circular_rp_10", "planar_rp_1000"])
@ONE_VS_N
def test_mixing_and_roughness_match_one_rank(scene):
    one, many = disturbed(scene, MPI.COMM_SELF), disturbed(scene, COMM)
    assert one["mixing"] > 0 and one["roughness"] > 0
    assert many["mixing"] == one["mixing"]
    assert many["roughness"] == pytest.approx(one["roughness"], rel=1e-12)
