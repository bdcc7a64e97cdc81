"""Physics in CI on the MPI communicator: the planar bubble at 10:1 as
shipped (dx 0.1, t in [0, 70]) stepped in-process on COMM_WORLD, against planar
Rayleigh-Plesset (eq. 16) integrated here, with exact conservation of the gas mass and of the
particles and the liquid slab's thickness (its incompressibility) held.

Everything asserted is reduced over the ranks first, so every rank sees the same verdict. The
measurement is the README's: ``R`` the gas area over the width, ``P_B`` the mean gas pressure.
About 40 s on 2 ranks (the gas's sound speed sets the step: about 1000 steps).
"""
import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, config
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD
SCENE = ROOT / "config" / "planar_rp_10.toml"
T_END, EVERY = 70.0, 0.5
TOL = 0.03                  # e_R_2, e_P_2 against planar RP; measured 0.013 / 0.012 on 2 ranks
TOL_MASS = 1e-12            # gas mass: the same masses, summed in another order at most
TOL_THICKNESS = 1e-5        # liquid slab thickness drift (relative); measured 1.0e-7 on 2 ranks


def planar_rp(t, R0, H, rho_L, P_B0, p0, amp, period):
    """Eq. 16 written out here: ``R'' = (P_B0 R0 / R - P_inf(t)) / (rho_L H)``."""
    from scipy.integrate import solve_ivp

    def rhs(tt, y):
        return (y[1], (P_B0 * R0 / y[0] - p0 - amp * math.sin(2 * math.pi * tt / period))
                / (rho_L * H))
    sol = solve_ivp(rhs, (0.0, float(t[-1])), [R0, 0.0], method="DOP853", rtol=1e-11,
                    atol=[1e-13, 1e-13], dense_output=True)
    assert sol.success
    R = sol.sol(t)[0]
    return R, P_B0 * R0 / R


def rel_error(x, x_ref) -> float:
    return float(np.linalg.norm(x - x_ref) / np.linalg.norm(x_ref - x_ref[0]))


@pytest.fixture(scope="module")
def planar_10():
    """Rows ``(t, R, P_B, gas mass, gas count, slab thickness, particle count)``, reduced."""
    cfg = config.load(SCENE, ())
    width = 1.0                               # the scene's periodic x extent
    sim = Simulation(cfg, COMM, [])
    p = sim.parts
    n = p.n_owned
    liq = p.phase[:n] == LIQUID
    y_liq = p.x[:n, 1][liq]
    top = COMM.allreduce(float(y_liq.max()) if y_liq.size else -np.inf, op=MPI.MAX)
    bottom = COMM.allreduce(float(y_liq.min()) if y_liq.size else np.inf, op=MPI.MIN)
    dx = cfg.scene.dx
    # the liquid's top and bottom rows, by id: their mean heights give the slab's thickness
    top_ids = np.concatenate(COMM.allgather(p.gid[:n][liq][y_liq > top - dx / 2]))
    bot_ids = np.concatenate(COMM.allgather(p.gid[:n][liq][y_liq < bottom + dx / 2]))

    def row():
        p, n = sim.parts, sim.parts.n_owned
        gas = p.phase[:n] == GAS
        yl = p.x[:n, 1]
        it, ib = np.isin(p.gid[:n], top_ids), np.isin(p.gid[:n], bot_ids)
        local = np.array([np.sum(p.m[:n][gas] / p.rho[:n][gas]), np.sum(p.p[:n][gas]),
                          np.count_nonzero(gas), np.sum(p.m[:n][gas]), np.sum(yl[it]),
                          np.count_nonzero(it), np.sum(yl[ib]), np.count_nonzero(ib), n])
        area, psum, ngas, mgas, yt, nt, yb, nb, count = COMM.allreduce(local, op=MPI.SUM)
        return [sim.t, area / width, psum / ngas, mgas, ngas, yt / nt - yb / nb, count]

    rows = [row()]
    next_out = EVERY
    while sim.t < T_END - 1e-12:
        sim.t_stop = min(next_out, T_END)      # land on the output times, as the runner does
        sim.step()
        if sim.t >= next_out - 1e-9:
            rows.append(row())
            next_out += EVERY
    rows = np.array(rows)
    assert COMM.allreduce(0 if np.array_equal(COMM.bcast(rows), rows) else 1) == 0
    sc = cfg.reference
    gas = cfg.phases["gas"]
    R, P = planar_rp(rows[:, 0], sc.R0, sc.R_inf - sc.R0, cfg.phases["liquid"].rho,
                     gas.rho * gas.c ** 2, cfg.ambient.p0, cfg.ambient.amplitude,
                     cfg.ambient.period)
    return rows, R, P


def test_planar_10_follows_planar_rp(planar_10):
    rows, R, P = planar_10
    assert rows[-1, 0] == pytest.approx(T_END)
    assert len(rows) >= 0.9 * T_END / EVERY            # the samples span the whole run
    e_R, e_P = rel_error(rows[:, 1], R), rel_error(rows[:, 2], P)
    if COMM.rank == 0:
        print(f"\nplanar 10:1 on {COMM.size} rank(s): e_R {e_R:.4f} e_P {e_P:.4f} "
              f"(tolerance {TOL})")
    assert e_R <= TOL and e_P <= TOL, (e_R, e_P)


def test_gas_mass_and_particles_are_conserved(planar_10):
    rows, _, _ = planar_10
    assert np.all(rows[:, 6] == rows[0, 6])                     # no particle lost or made
    assert np.all(rows[:, 4] == rows[0, 4])                     # every gas particle stays
    drift = np.max(np.abs(rows[:, 3] / rows[0, 3] - 1))
    assert drift <= TOL_MASS, drift


def test_liquid_slab_keeps_its_thickness(planar_10):
    """Incompressible liquid: the slab's thickness (top row minus bottom row, same ids) holds
    while the slab travels ~0.3 up and down with the bubble."""
    rows, _, _ = planar_10
    thick = rows[:, 5] / rows[0, 5] - 1
    travel = np.ptp(rows[:, 1]) / rows[0, 1]
    if COMM.rank == 0:
        print(f"slab thickness drift {np.max(np.abs(thick)):.2e} "
              f"(bound {TOL_THICKNESS}); bubble excursion {travel:.3f} of R0")
    assert travel > 0.05                                        # it did move
    assert np.max(np.abs(thick)) <= TOL_THICKNESS
