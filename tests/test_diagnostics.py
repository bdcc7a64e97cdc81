"""Interface-quality diagnostics: mixing reads 0 on every ordered initial scene and counts
particles moved into the other phase; roughness is the RMS deviation from the fitted interface."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, config
from cisph_par.diagnostics import interface_gas, measure
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent
SCENES = ("circular_rp_10", "laplace_static", "planar_rp_1000")


def make(scene: str, dx: float = 0.1) -> Simulation:
    cfg = config.load(ROOT / "config" / f"{scene}.toml", (f"scene.dx={dx}",))
    return Simulation(cfg, MPI.COMM_SELF, [])


def fluid_count(sim) -> int:
    ph = sim.parts.phase[:sim.parts.n_owned]
    return int(np.count_nonzero((ph == GAS) | (ph == LIQUID)))


@pytest.mark.parametrize("scene", SCENES)
def test_mixing_is_zero_at_start(scene):
    assert measure(make(scene))["mixing"] == 0.0


def test_mixing_counts_particles_moved_into_the_other_phase():
    sim = make("circular_rp_10")
    p, n = sim.parts, sim.parts.n_owned
    gas = np.flatnonzero(p.phase[:n] == GAS)
    # three gas particles deep in the liquid annulus (0.5 < r < 1.5), off its lattice points
    for k, ang in zip(gas[:3], (0.3, 2.4, 4.5)):
        p.x[k] = 1.013 * np.array([np.cos(ang), np.sin(ang)])
    sim.rebuild()
    assert measure(sim)["mixing"] == pytest.approx(3 / fluid_count(sim))
    # and two liquid particles near the bubble's centre count alike
    p, n = sim.parts, sim.parts.n_owned
    liq = np.flatnonzero(p.phase[:n] == LIQUID)
    p.x[liq[0]], p.x[liq[1]] = (0.013, 0.021), (-0.11, 0.07)
    sim.rebuild()
    assert measure(sim)["mixing"] == pytest.approx(5 / fluid_count(sim))


def test_roughness_at_start():
    """The planar interface is one flat row; the ring-filled circle (settled) is nearly round;
    a lattice-filled circle has its staircase."""
    assert measure(make("planar_rp_1000"))["roughness"] < 1e-9
    assert measure(make("circular_rp_10"))["roughness"] < 0.05
    cfg = config.load(ROOT / "config" / "circular_rp_10.toml",
                      ("scene.dx=0.1", "region.0.lattice=square", "region.1.lattice=staggered",
                       "time.settle=0", "phase.gas.calibrate_mass=false"))
    assert 0.15 < measure(Simulation(cfg, MPI.COMM_SELF, []))["roughness"] < 0.35


def test_planar_roughness_is_the_rms_displacement():
    sim = make("planar_rp_1000")
    p, dx = sim.parts, sim.dx
    top = np.flatnonzero(interface_gas(p, sim._geom(), dx))
    assert len(top) == 10
    sign = np.where(np.arange(len(top)) % 2 == 0, 1.0, -1.0)
    p.x[top, 1] += 0.2 * dx * sign            # mean height kept, RMS deviation 0.2 dx
    sim.rebuild()
    assert measure(sim)["roughness"] == pytest.approx(0.2, rel=1e-9)


def test_circular_roughness_grows_with_radial_displacement():
    sim = make("circular_rp_10")
    p, n, dx = sim.parts, sim.parts.n_owned, sim.dx
    r0 = measure(sim)["roughness"]
    ring = np.flatnonzero(interface_gas(p, sim._geom(), dx))
    centre = p.x[:n][p.phase[:n] == GAS].mean(axis=0)
    rel = p.x[ring] - centre
    order = np.argsort(np.argsort(np.arctan2(rel[:, 1], rel[:, 0])))
    out = (order % 2 == 0).astype(float)      # every other particle round the ring, outwards
    delta = 0.5
    p.x[ring] += (delta * dx * out / np.linalg.norm(rel, axis=1))[:, None] * rel
    sim.rebuild()
    # the deviation of the displaced ring about its mean (the centroid moves by 1e-4 dx)
    expected = np.std(np.linalg.norm(rel, axis=1) + delta * dx * out) / dx
    rough = measure(sim)["roughness"]
    assert rough == pytest.approx(expected, rel=1e-3)
    assert rough > 1.5 * r0
    # a uniform outward shift is absorbed by the fitted radius
    sim = make("circular_rp_10")
    p = sim.parts
    p.x[ring] += (0.3 * dx / np.linalg.norm(rel, axis=1))[:, None] * rel
    sim.rebuild()
    assert measure(sim)["roughness"] == pytest.approx(r0, rel=0.05)
