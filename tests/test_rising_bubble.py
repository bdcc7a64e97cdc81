"""The rising bubble's closed tank (config/rising_bubble_tc1.toml): with the ambient at the
gas's pressure the gas settles in place against the held liquid; with the ambient at 0 the
liquid's gaps read the gas's whole pressure as over-pressure and the gas leaks into the liquid
(docs/validation.md, section 22). The benchmark itself does not hold yet; see there."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, config
from cisph_par.diagnostics import measure
from cisph_par.integrator import Simulation
from cisph_par.scene import build

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "config" / "rising_bubble_tc1.toml"


def _settled(*sets: str) -> tuple:
    """(mixing, the gas's largest displacement over dx) after the scene's settling, dx 0.05."""
    cfg = config.load(SCENE, ("scene.dx=0.05",) + sets)
    start = build(cfg)
    x0 = np.empty_like(start.x)
    x0[start.gid] = start.x
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    p, n = sim.parts, sim.parts.n_owned
    gas = p.phase[:n] == GAS
    moved = np.linalg.norm(p.x[:n][gas] - x0[p.gid[:n][gas]], axis=1).max() / sim.dx
    return measure(sim, names=("conservation",))["mixing"], moved


def test_the_gas_settles_in_place_with_the_ambient_at_its_pressure():
    cfg = config.load(SCENE)
    gas = cfg.phases["gas"]
    assert cfg.ambient.p0 == pytest.approx(gas.rho * gas.c ** 2)   # the scene's own choice
    mixing, moved = _settled()
    # the gas's rings move into the gap the liquid's rings leave (a fraction of dx)
    assert mixing == 0.0 and moved < 0.5


def test_the_gas_leaks_with_the_ambient_at_zero():
    """The documented failure this scene's p0 avoids (measured: mixing 0.037, the gas moved
    up to 9 dx)."""
    mixing, moved = _settled("ambient.p0=0.0")
    assert mixing > 0.01 and moved > 2.0
