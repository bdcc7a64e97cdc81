"""The ring lattice, gas mass calibration and the settling start (a circular bubble
that starts in equilibrium)."""
import math
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, analysis, config, scene
from cisph_par.errors import InputError
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent
RINGS = ("region.0.lattice=rings", "region.1.lattice=rings")


@pytest.mark.parametrize("r_in,r_out,dx", [(0.0, 0.5, 0.05), (0.5, 1.5, 0.1), (0.25, 1.25, 0.05),
                                          (0.0, 0.3, 0.1)])
def test_rings_fill_the_area_exactly_and_evenly(r_in, r_out, dx):
    pts, area = scene.rings((0.3, -0.2), r_in, r_out, dx)
    assert area.sum() == pytest.approx(math.pi * (r_out ** 2 - r_in ** 2), rel=1e-12)
    r = np.hypot(pts[:, 0] - 0.3, pts[:, 1] + 0.2)
    if r_in == 0.0:     # a disc: a centre point, rings at k dr, (K + 1/2) dr = r_out
        dr = r_out / (int(round(r_out / dx)) + 0.5)
        assert r.min() == 0.0 and np.count_nonzero(r == 0.0) == 1
    else:
        dr = (r_out - r_in) / round((r_out - r_in) / dx)
        assert r.min() == pytest.approx(r_in + 0.5 * dr)
    assert r.max() == pytest.approx(r_out - 0.5 * dr)
    # every point's area is within 12% of dr dx away from the centre's first rings (a disc of 3 dx
    # has dr = dx / 1.17 and rings of 6k points: 0.90 dr dx)
    outer = r > r_in + 2.5 * dx
    assert np.all(np.abs(area[outer] / (dr * dx) - 1) < 0.12)
    # no two points closer than 0.8 dx: the packing has no holes and no clumps
    from scipy.spatial import cKDTree
    d, _ = cKDTree(pts).query(pts, k=2)
    assert d[:, 1].min() > 0.8 * dx and np.median(d[:, 1]) < 1.05 * dx


@pytest.mark.parametrize("r_in,r_out,dx", [(0.0, 0.5, 0.025), (0.5, 1.5, 0.05)])
def test_rings_have_six_fold_symmetry(r_in, r_out, dx):
    """A turn by 60 degrees maps the packing onto itself (so it seeds no shape mode below 6),
    and by 30 degrees does not (it is not finer than 6-fold by accident)."""
    pts, _ = scene.rings((0.0, 0.0), r_in, r_out, dx)
    assert np.all(analysis.rotation_partner(pts, 6, tol=1e-12) >= 0)
    assert not np.all(analysis.rotation_partner(pts, 12, tol=1e-12) >= 0)


def test_asymmetry_is_zero_for_a_symmetric_state_and_finds_a_broken_one():
    """``analysis.asymmetry`` (scripts/symmetry.py): a swirling, expanding flow on the 6-fold
    packing keeps its symmetry to round-off; moving and kicking one particle shows up at that
    particle and at the one whose image it is, and nowhere else."""
    pts, _ = scene.rings((0.0, 0.0), 0.0, 0.5, 0.05)
    partner = analysis.rotation_partner(pts, 6)
    v = 0.3 * pts + 0.7 * np.stack([-pts[:, 1], pts[:, 0]], axis=1)    # expansion + rotation
    x = 1.1 * pts
    ax, av = analysis.asymmetry(x, v, partner, 6)
    assert ax.max() < 1e-14 and av.max() < 1e-14
    k = 17
    x[k] += (1e-3, 0.0)
    v[k] += (0.0, 2e-3)
    ax, av = analysis.asymmetry(x, v, partner, 6)
    hit = {k, int(np.flatnonzero(partner == k)[0])}
    assert set(np.flatnonzero(ax > 1e-12)) == hit and set(np.flatnonzero(av > 1e-12)) == hit
    assert ax[k] == pytest.approx(1e-3, rel=1e-9) and av[k] == pytest.approx(2e-3, rel=1e-9)


def test_ring_scene_has_exact_phase_areas_and_a_smooth_interface():
    cfg = config.load(ROOT / "config" / "circular_rp_10.toml", ("scene.dx=0.05",) + RINGS)
    p = scene.build(cfg)
    gas, liq = p.phase == GAS, p.phase == LIQUID
    assert np.sum(p.m[gas] / p.rho[gas]) == pytest.approx(math.pi * 0.25, rel=1e-12)
    assert np.sum(p.m[liq] / p.rho[liq]) == pytest.approx(math.pi * (2.25 - 0.25), rel=1e-12)
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    # the outer gas ring and the inner liquid ring sit half their spacings either side of
    # R0 = 0.5: the liquid's dx, the gas disc's 0.5 / 10.5
    assert r[gas].max() == pytest.approx(0.5 - 0.25 / 10.5) and r[liq].min() == pytest.approx(0.525)


@pytest.mark.parametrize("shape", ['{ type = "box", lower = [0, 0], upper = [1, 1] }'])
def test_rings_refuse_other_shapes(shape, tmp_path):
    text = (ROOT / "config" / "circular_rp_10.toml").read_text()
    text = text.replace('shape = { type = "circle", center = [0.0, 0.0], radius = 0.5 }',
                        f"shape = {shape}")
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(InputError, match="rings"):      # refused when the scene is read
        scene.build(config.load(f, ("region.1.lattice=rings",)))


def _sim(*sets):
    cfg = config.load(ROOT / "config" / "circular_rp_10.toml",
                      ("scene.dx=0.1", "time.t_end=1") + RINGS + sets)
    return cfg, Simulation(cfg, MPI.COMM_SELF, [])


def test_calibrated_gas_starts_at_its_density():
    """Uncalibrated, the summation reads the rings near the interface and the centre off rho_0
    (the kernel sum of a ring packing is not the staggered lattice's); calibrated, every gas
    particle starts at rho_0 and P_B0."""
    for cal, lo, hi in (("false", 1e-3, 1.0), ("true", 0.0, 1e-6)):
        cfg, sim = _sim(f"phase.gas.calibrate_mass={cal}", "time.settle=0")
        n = sim.parts.n_owned
        gas = sim.parts.phase[:n] == GAS
        dev = np.max(np.abs(sim.parts.rho[:n][gas] / cfg.phases["gas"].rho - 1))
        assert lo <= dev < hi, (cal, dev)


def test_settling_holds_the_liquid_and_resets_the_clock():
    cfg, sim = _sim("phase.gas.calibrate_mass=true", "time.settle=1.0")
    p0 = scene.build(cfg)
    n = sim.parts.n_owned
    order = np.argsort(sim.parts.gid[:n])
    x, ph = sim.parts.x[:n][order], sim.parts.phase[:n][order]
    liq, gas = ph == LIQUID, ph == GAS
    assert sim.t == 0.0 and sim.step_no == 0 and sim.settle_steps > 10
    assert np.all(sim.parts.v[:n] == 0.0)
    np.testing.assert_array_equal(x[liq], p0.x[liq])                 # the liquid was held
    assert np.max(np.linalg.norm(x[gas] - p0.x[gas], axis=1)) > 1e-5   # the gas moved
    # and it starts at rho_0 again: P_B = P_B0, no pressure noise
    p = sim.parts.p[:n][sim.parts.phase[:n] == GAS]
    assert np.max(np.abs(p / 22.0 - 1)) < 1e-6


def test_settling_reports_progress_each_tenth(capsys):
    """Simulation(progress=...) is called at each tenth of the settling, and the runner's
    printer gives one header line, then a line per call (rank 0, not with --quiet)."""
    import argparse
    from cisph_par.runner import _settle_progress
    calls = []
    cfg = config.load(ROOT / "config" / "circular_rp_10.toml",
                      ("scene.dx=0.1", "time.t_end=1", "time.settle=1.0") + RINGS)
    sim = Simulation(cfg, MPI.COMM_SELF, [], progress=lambda t, d, k: calls.append((t, d, k)))
    t = np.array([c[0] for c in calls])
    assert 9 <= len(calls) <= 11 and np.all(np.diff(t) > 0) and t[-1] >= 1.0
    assert calls[-1][2] == sim.settle_steps
    args = argparse.Namespace(quiet=False, scene="config/circular_rp_10.toml")
    show = _settle_progress(MPI.COMM_SELF, args)
    show(0.1, 1.0, 5)
    show(0.2, 1.0, 10)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and "settling the gas for 1 time units" in out[0]
    assert out[1].startswith("settling") and out[2].startswith("settling")
    assert _settle_progress(MPI.COMM_SELF, argparse.Namespace(quiet=True, scene="x")) is None


def test_settled_bubble_holds_still():
    """The static ring bubble (10:1, R = 0.5, dx 0.1) over its first 5 time units: settled, the
    liquid's largest speed is 0.49 times 1e-2 sqrt(S / (rho_L R)) and P_B - P_inf stays within
    -0.3% and +1.8% of S/R; unsettled, the gas rows move into the gap between the two packings
    and the speed is 1.4 times the bound."""
    out = {}
    for settle in ("0", "4"):
        cfg = config.load(ROOT / "config" / "laplace_static.toml",
                          ("scene.dx=0.1", "time.t_end=5", f"time.settle={settle}"))
        sim = Simulation(cfg, MPI.COMM_SELF, [])
        vmax, yl = 0.0, []
        while sim.t < 5.0:
            sim.step()
            n = sim.parts.n_owned
            ph = sim.parts.phase[:n]
            gas = ph == GAS
            vmax = max(vmax, float(np.sqrt(np.max(np.sum(sim.parts.v[:n][ph == LIQUID] ** 2, 1)))))
            R = math.sqrt(np.sum(sim.parts.m[:n][gas] / sim.parts.rho[:n][gas]) / math.pi)
            yl.append((np.mean(sim.parts.p[:n][gas]) - 20.0) * R)
        out[settle] = (vmax / (1e-2 * math.sqrt(1.0 / (1000.0 * 0.5))), np.array(yl))
    assert out["4"][0] < 1.0 and out["4"][0] < 0.5 * out["0"][0], (out["4"][0], out["0"][0])
    assert np.all(np.abs(out["4"][1] - 1.0) < 0.03)
