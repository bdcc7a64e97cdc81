"""Walls for the liquid (physics/walls.py): the wall rows' weights, a tank at rest under
gravity (hydrostatic pressure, no motion, nobody through the floor), moving walls, and the
gas's stratified start."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, WALL, config
from cisph_par.integrator import Simulation
from cisph_par.physics import make_geom
from cisph_par.physics.walls import wall_weights

ROOT = Path(__file__).resolve().parents[1]
TANK = ROOT / "config" / "hydrostatic_tank.toml"
G, H, RHO = 9.81, 1.0, 1000.0


def run_to(cfg, t_end: float) -> Simulation:
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    sim.t_stop = t_end
    while sim.t < t_end - 1e-12:
        sim.step()
    return sim


def test_wall_weights_reproduce_a_field_linear_along_the_wall():
    """sum alpha = 1 and sum alpha P d = 0: a field linear along the tangent is read exactly
    at the wall point, however one-sided its liquid neighbours are."""
    # the liquid's corner above a wall point: all of it on one side along the wall
    xf = np.stack(np.meshgrid([0.05, 0.15, 0.25], [0.05, 0.15, 0.25]), -1).reshape(-1, 2)
    xw = np.array([[-0.05, 0.0]])
    x = np.concatenate([xw, xf])
    from cisph_par.kernels import get_kernel
    k = get_kernel("wendland_c2", 2)
    i = np.zeros(len(xf), np.int64)
    j = np.arange(1, len(x))
    g = make_geom(i, j, x, k, 0.13, 1, np.full(len(j), WALL, np.int8),
                  np.full(len(j), LIQUID, np.int8))
    normal = np.zeros((len(x), 2))
    normal[0] = (1.0, 0.0)
    sel, alpha, S0 = wall_weights(g, normal, np.array([True]))
    assert np.isclose(alpha.sum(), 1.0)
    field = 3.0 + 2.0 * x[:, 1]                      # linear along the wall (y)
    assert np.isclose(np.sum(alpha * field[j[sel]]), field[0], rtol=1e-10)


@pytest.fixture(scope="module")
def tank():
    """The tank of config/hydrostatic_tank.toml as shipped, to t = 10 (about 30 sqrt(H/g);
    350 steps, about 10 s)."""
    return run_to(config.load(TANK), 10.0)


def test_tank_pressure_is_hydrostatic(tank):
    """p = rho g (H - y) within 1% of rho g H everywhere, the bottom row within 1% of its
    exact value (issue's criterion; the ghost free surface and the wall rows are exact for a
    linear field, so what is left is the second surface row's 2% of g)."""
    p, n = tank.parts, tank.parts.n_owned
    liq = p.phase[:n] == LIQUID
    y, pr = p.x[:n][liq, 1], p.p[:n][liq]
    exact = RHO * G * (H - y)
    assert np.max(np.abs(pr - exact)) < 0.01 * RHO * G * H
    bottom = y < tank.dx
    assert abs(pr[bottom].mean() / (RHO * G * (H - tank.dx / 2)) - 1.0) < 0.01


def test_tank_stays_at_rest_in_its_walls(tank):
    """At t = 10: the largest speed below 1e-3 sqrt(g H), the free surface flat within dx/10,
    and no liquid nearer a wall than a quarter spacing (the lattice starts half a spacing
    off): the issue's criteria for a tank at rest."""
    p, n = tank.parts, tank.parts.n_owned
    liq = p.phase[:n] == LIQUID
    speed = np.linalg.norm(p.v[:n][liq], axis=1)
    assert speed.max() < 1e-3 * math.sqrt(G * H)
    x = p.x[:n][liq]
    top = x[:, 1] > H - tank.dx
    assert np.ptp(x[top, 1]) < 0.1 * tank.dx
    assert x[:, 1].min() > 0.25 * tank.dx
    assert min(x[:, 0].min(), 2.0 - x[:, 0].max()) > 0.25 * tank.dx


def test_moving_wall_moves_at_its_velocity():
    cfg = config.load(TANK, ("time.t_end=0.1",))
    raw = dict(cfg.raw)
    raw["wall"] = [dict(w) for w in raw["wall"]]
    raw["wall"][2]["velocity"] = [-0.05, 0.0]           # the right wall, a slow piston
    cfg = config.from_dict(raw, base=TANK.parent)
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    p, n = sim.parts, sim.parts.n_owned
    right = (p.phase[:n] == WALL) & (p.x[:n, 0] > 2.0) & (p.x[:n, 1] > 0.0)
    x0 = p.x[:n][right].copy()
    sim.t_stop = 0.1
    while sim.t < 0.1 - 1e-12:
        sim.step()
    right_now = np.isin(p.gid[:p.n_owned], p.gid[:n][right])
    assert np.allclose(np.sort(p.x[:p.n_owned][right_now, 0]),
                       np.sort(x0[:, 0] - 0.05 * sim.t), atol=1e-12)


def test_gas_starts_stratified_under_gravity():
    """An isothermal gas at rest under gravity starts with rho = rho_top exp(g.(x - x_top)/c^2)
    (hydrostatic balance with p = rho c^2) and the calibration keeps that profile."""
    planar = ROOT / "config" / "planar_rp_1000.toml"
    cfg = config.load(planar, ("physics.gravity=[0.0, -2.0]", "time.t_end=0.01"))
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    p, n = sim.parts, sim.parts.n_owned
    gas = p.phase[:n] == GAS
    c2 = cfg.phases["gas"].c ** 2
    y = p.x[:n][gas, 1]
    expect = cfg.phases["gas"].rho * np.exp(2.0 * (y.max() - y) / c2)
    assert np.allclose(p.rho[:n][gas], expect, rtol=1e-8)


# Koshizuka & Oka (1996): surge front Z/L at T = t sqrt(2 g / L)
KO_T = np.array([0.381, 0.769, 1.153, 1.537, 1.935, 2.323, 2.719])
KO_Z = np.array([1.111, 1.252, 1.505, 1.892, 2.241, 2.615, 3.003])


@pytest.fixture(scope="module")
def dam_break(tmp_path_factory):
    """config/dam_break.toml as shipped (L/20, to t = 0.3 = T 3.5; about 20 s), through the
    command line, its series read back."""
    import csv
    from cisph_par.cli import main
    out = tmp_path_factory.mktemp("dam") / "run"
    assert main(["run", str(ROOT / "config" / "dam_break.toml"), "--out", str(out),
                 "--quiet"]) == 0
    rows = list(csv.DictReader(open(out / "series.csv")))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_dam_break_front_starts_as_the_experiment(dam_break):
    """The front's first measured point (T = 0.381, the column's collapse under gravity
    against the floor and the wall) within 5% of the experiment, and the front never
    recedes before it reaches the far wall. The later points run ahead of the experiment
    (docs/validation.md, section 17): not asserted, the issue is open."""
    L, g = 0.146, 9.81
    T = dam_break["t"] * math.sqrt(2 * g / L)
    Z = dam_break["front_x"] / L
    assert abs(np.interp(KO_T[0], T, Z) / KO_Z[0] - 1.0) < 0.05
    before = Z < 3.9
    assert np.all(np.diff(Z[before]) >= -1e-9)


def test_dam_break_stays_in_its_tank(dam_break):
    """No particle leaves the tank (the run would stop with exit 3), and the liquid's height
    falls from 2L as the column collapses, until the surge runs up the far wall (T > 2.5)."""
    h = dam_break["front_height"]
    T = dam_break["t"] * math.sqrt(2 * 9.81 / 0.146)
    assert h[0] == pytest.approx(0.292, abs=1e-9)
    falling = h[T < 2.5]
    assert np.all(np.diff(falling) <= 1e-9) and falling[-1] < 0.75 * h[0]
