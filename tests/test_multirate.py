"""Multi-rate stepping (``time.substeps``): the gas's acoustic sub-steps within one liquid
step (:meth:`cisph_par.integrator.Simulation.time_step`, ``_substeps``)."""
import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, WALL, config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "config" / "planar_rp_1000.toml"


def planar(substeps: int) -> Simulation:
    cfg = config.load(PLANAR, (f"time.substeps={substeps}",))
    return Simulation(cfg, MPI.COMM_SELF, [])


def limits(sim) -> dict:
    lim = {"dt_max": sim.cfg.time.dt_max}
    for m in sim.models:
        for key, value in m.dt_limits(sim, 0.0).items():
            lim[key] = min(value, lim.get(key, math.inf))
    return lim


@pytest.mark.parametrize("cap", [1, 4, 1000])
def test_the_liquid_steps_the_most_whole_acoustic_steps_its_limits_allow(cap):
    """``k = min(substeps, floor(liquid limit / acoustic limit))`` while the acoustic limit
    binds (a liquid at rest: no advective limit)."""
    sim = planar(cap)
    dt, name, k = sim.time_step()
    lim = limits(sim)
    assert name == "acoustic" and dt == pytest.approx(lim["acoustic"])
    liquid = min(v for key, v in lim.items() if key != "acoustic")
    assert liquid / lim["acoustic"] > 4        # the case needs room for sub-steps
    assert k == min(cap, math.floor(liquid / lim["acoustic"]))


@pytest.mark.parametrize("frac", [0.3, 1.0, 1.4])
def test_a_liquid_step_lands_on_the_output_time(frac):
    """Within 1.5 liquid steps of the output, the liquid step is the whole gap (or half of it),
    in whole sub-steps no longer than the acoustic limit."""
    sim = planar(1000)
    dt0, _, k0 = sim.time_step()
    sim.t_stop = sim.t + frac * k0 * dt0
    dt, _, k = sim.time_step()
    whole = sim.t_stop - sim.t if frac <= 1 else 0.5 * (sim.t_stop - sim.t)
    assert k * dt == pytest.approx(whole, rel=1e-12) and dt <= dt0 * (1 + 1e-12)
    assert k == math.ceil(whole / dt0 * (1 - 1e-12))


def test_sub_steps_move_the_liquid_at_its_new_velocity_and_step_the_gas():
    """One liquid step of ``k`` sub-steps: the clock and the liquid move by ``k dt`` (at the
    velocity the projection gave it), the walls stay, the gas steps ``k`` times; the liquid's
    velocity and pressure are those of its one PPE solve."""
    sim = planar(8)
    sim.t_stop = math.inf
    for _ in range(3):          # under way: the liquid moves
        sim.step()
    n = sim.parts.n_owned
    gid = sim.parts.gid[:n].copy()
    x0 = dict(zip(gid, sim.parts.x[:n].copy()))
    t0, subs0 = sim.t, sim.substeps_done
    info = sim.step()
    assert info.substeps == 8 and sim.substeps_done - subs0 == 7
    assert sim.t - t0 == pytest.approx(info.dt, rel=1e-12)
    n = sim.parts.n_owned
    ph, x, v = sim.parts.phase[:n], sim.parts.x[:n], sim.parts.v[:n]
    start = np.array([x0[g] for g in sim.parts.gid[:n]])
    liq, wall, gas = ph == LIQUID, ph == WALL, ph == GAS
    assert np.allclose(x[liq] - start[liq], info.dt * v[liq], rtol=1e-10, atol=1e-14)
    assert np.array_equal(x[wall], start[wall])
    assert np.abs(v[liq]).max() > 0 and np.abs(v[gas]).max() > 0
    # the gas moved by its sub-steps' velocities, not by k dt times its last one
    assert not np.allclose(x[gas] - start[gas], info.dt * v[gas], rtol=1e-6, atol=0)


def test_the_default_is_single_rate_but_the_planar_scenes_sub_step():
    """Multi-rate stepping is a scene's choice: it moves some validated scenes by more than
    10% (the circular bubble at dx 0.05, the collapse; docs/validation.md, section 13.9) and
    lowers both errors on the paper's planar bubble, whose scenes ship with it."""
    assert config.load(ROOT / "config" / "circular_rp_1000.toml").time.substeps == 1
    for name in ("planar_rp_1000", "planar_rp_100", "planar_rp_10"):
        assert config.load(ROOT / "config" / f"{name}.toml").time.substeps == 64, name
    # the walled bubble sub-stepped is worse over its whole period (0.013 against 0.0034)
    assert config.load(ROOT / "config" / "planar_rp_walls_1000.toml").time.substeps == 1


def test_one_substep_is_the_single_rate_step():
    """``substeps = 1`` never sub-steps; the held fields are not even made."""
    sim = planar(1)
    sim.t_stop = math.inf
    for _ in range(3):
        assert sim.step().substeps == 1
    assert sim.substeps_done == 0 and "acc_held" not in sim.parts.f


def test_substeps_is_checked():
    with pytest.raises(config.InputError, match="time.substeps"):
        config.load(PLANAR, ("time.substeps=0",))


def test_the_gas_viscosity_limits_the_gas_step_not_the_liquids():
    """The circular bubble at 100:1 (gas ``nu = 0.05``, liquid 1e-3): its gas's viscous limit
    is below twice the acoustic one, yet the liquid steps several gas steps, bound by the
    capillary limit; the gas's own step stays within both gas limits."""
    cfg = config.load(ROOT / "config" / "circular_rp_100.toml",
                      ("scene.dx=0.1", "time.settle=0", "time.substeps=64"))
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    lim = limits(sim)
    assert lim["gas viscous"] < 2 * lim["acoustic"] < lim["viscous"]
    dt, name, k = sim.time_step()
    assert name == "acoustic" and dt <= min(lim["acoustic"], lim["gas viscous"])
    assert k == math.floor(lim["capillary"] / lim["acoustic"]) >= 3
