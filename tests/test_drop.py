"""The oscillating drop (issue 16, case 2; ``config/oscillating_drop.toml``): the perturbed
shapes that start it, the theory it is held to, and a coarse run against that theory.

Theory (``cisph_par.analysis``; docs/validation.md, section 21): a 2D drop of radius ``R``
oscillates in mode ``n`` at Lamb's ``omega^2 = (n^3 - n) sigma / ((rho_l + rho_g) R^3)``; its
amplitude decays at ``gamma = 2 n (n - 1) nu / R^2`` (potential flow's dissipation). The
scene's stress form of the liquid's viscosity dissipates that ``2 mu int e:e``; Morris'
Laplacian alone (the support cut at the interface) dissipates about half of it
(docs/method.md, "Viscosity").
"""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_physics_ci import _Runs

from cisph_par import GAS, LIQUID, WALL, analysis, config, scene
from cisph_par.config import Shape
from cisph_par.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "config" / "oscillating_drop.toml"


# ----------------------------------------------------------------------------- the shapes
def _moments_deformation(x: np.ndarray, vol: np.ndarray) -> float:
    c = vol @ x / vol.sum()
    d = x - c
    ixx, iyy = vol @ d[:, 0] ** 2, vol @ d[:, 1] ** 2
    return (ixx - iyy) / (ixx + iyy)


@pytest.mark.parametrize("eps", [0.05, -0.2, 0.4])
@pytest.mark.parametrize("dx", [0.1, 0.037])
def test_a_perturbed_disc_keeps_its_area_and_has_its_shape(eps: float, dx: float) -> None:
    """The ring packing mapped onto ``r = R s(theta)``: the areas add up to ``pi R^2`` to
    round-off at every amplitude (``mean(s^2) = 1``), every point lies inside, and the
    outermost ring sits at ``R s(theta)`` less half a ring spacing scaled by the same ``s``."""
    R, c = 0.5, np.array([0.3, -0.2])
    sh = Shape(type="circle", center=tuple(c), radius=R, mode=2, amplitude=eps)
    pts, vol = scene._fill_rings(sh, 2, dx)
    assert vol.sum() == pytest.approx(math.pi * R * R, rel=1e-12)
    assert np.all(scene.inside(sh, pts)) and np.all(vol > 0)
    r = np.linalg.norm(pts - c, axis=1)
    s = scene.radial_scale(sh, pts)
    k = max(int(R / dx + 1e-9), 0)
    dr = R / (k + 0.5)
    outer = np.isclose(r / s, k * dr)
    assert outer.sum() >= 6 and np.allclose(r[outer], (R - 0.5 * dr) * s[outer])
    lo, up = config.shape_bounds(sh, 2)
    assert np.all(pts >= np.asarray(lo)) and np.all(pts <= np.asarray(up))


@pytest.mark.parametrize("eps", [0.05, 0.3])
def test_a_perturbed_annulus_fits_around_the_disc(eps: float) -> None:
    """The annulus's inner circle moves onto the disc's ``R s(theta)``, its outer circle stays
    round; its areas add up to ``pi (r_o^2 - r_i^2)``; no point of it lies in the disc."""
    dx, c = 0.05, (0.0, 0.0)
    disc = Shape(type="circle", center=c, radius=0.5, mode=2, amplitude=eps)
    ring = Shape(type="annulus", center=c, r_inner=0.5, r_outer=1.0, mode=2, amplitude=eps)
    pts, vol = scene._fill_rings(ring, 2, dx)
    assert vol.sum() == pytest.approx(math.pi * (1.0 - 0.25), rel=1e-12)
    assert np.all(scene.inside(ring, pts)) and not np.any(scene.inside(disc, pts))
    r = np.linalg.norm(pts, axis=1)
    s = scene.radial_scale(ring, pts)
    a = 0.5 * (s - 1.0)                            # the inner circle's displacement
    gap_in, gap_out = r - 0.5 * s, 1.0 - r
    inner, outer = gap_in < 0.75 * dx, gap_out < 0.75 * dx
    # the map r' = r + a (r_o - r) / (r_o - r_i) squeezes the gaps (dr/2 = dx/2 here) by the
    # same factor 1 - a / (r_o - r_i) at both ends: the outer circle itself stays round
    assert inner.sum() >= 6 and outer.sum() >= 6
    assert np.allclose(gap_in[inner], 0.5 * dx * (1 - a[inner] / 0.5))
    assert np.allclose(gap_out[outer], 0.5 * dx * (1 - a[outer] / 0.5))


def test_the_scene_is_the_drop_the_theory_refers_to() -> None:
    """``config/oscillating_drop.toml`` as built: the liquid's area is ``pi R^2``, the gas's
    ``pi (R_w^2 - R^2)``, both exact; the liquid's area-moment deformation is that of
    ``r = R s(theta)`` (:func:`analysis.mode2_deformation`; the ring packing's quadrature
    differs by 0.2%); the packing is point-symmetric about the centre (so the drop has no
    reason to move), and the walls are rings."""
    cfg = config.load(SCENE)
    drop = cfg.regions[1].shape
    assert drop.type == "circle" and drop.mode == 2
    assert cfg.regions[0].shape.amplitude == drop.amplitude      # the gas ring fits the drop
    init = scene.build(cfg)
    vol = init.m / init.rho
    liq, gas = init.phase == LIQUID, init.phase == GAS
    R, Rw = drop.radius, cfg.walls[0].shape.r_inner
    assert vol[liq].sum() == pytest.approx(math.pi * R * R, rel=1e-12)
    assert vol[gas].sum() == pytest.approx(math.pi * (Rw * Rw - R * R), rel=1e-12)
    D = _moments_deformation(init.x[liq], vol[liq])
    assert D == pytest.approx(analysis.mode2_deformation(drop.amplitude), rel=0.005)
    from scipy.spatial import cKDTree
    for sel in (liq, gas, init.phase == WALL):
        d, _ = cKDTree(init.x[sel]).query(-init.x[sel])
        assert d.max() < 1e-9


@pytest.mark.parametrize("shape,match", [
    ({"type": "circle", "center": [0, 0], "radius": 0.5, "amplitude": 0.1}, r"mode: required"),
    ({"type": "circle", "center": [0, 0], "radius": 0.5, "mode": 2, "amplitude": 0.6},
     r"amplitude: must lie in \[-0.5, 0.5\]"),
    ({"type": "circle", "center": [0, 0], "radius": 0.5, "mode": 1, "amplitude": 0.1},
     r"mode: must be >= 2"),
    ({"type": "circle", "center": [0, 0], "radius": 0.5, "mode": 2.0, "amplitude": 0.1},
     r"mode: must be an integer"),
    ({"type": "annulus", "center": [0, 0], "r_inner": 0.5, "r_outer": 0.52, "mode": 2,
      "amplitude": 0.1}, r"smaller than r_outer \(r_inner perturbed, at its largest\)"),
    ({"type": "box", "lower": [-1, -1], "upper": [1, 1], "mode": 2}, r"shape.mode: unknown key"),
])
def test_the_perturbation_keys_are_checked(shape: dict, match: str) -> None:
    raw = tomllib.loads(SCENE.read_text())
    raw["region"][1]["shape"] = shape
    with pytest.raises(InputError, match=match):
        config.from_dict(raw)


# ----------------------------------------------------------------------------- the theory
def test_lamb_frequency_and_the_viscous_decay() -> None:
    """Lamb's 2D frequency is its formula; the decay rate is checked against its own
    derivation done numerically (the dissipation ``2 mu int e:e`` and kinetic energy of
    ``phi = r^n cos n theta`` by quadrature on the disc, ``gamma = D / (4 K)``) and against
    the planar capillary wave's ``2 nu k^2`` (Lamb, sec. 349) at large ``n``, ``k = n / R``."""
    w = analysis.lamb_frequency_2d(2, 1.0, 1000.0, 1.0, 0.5)
    assert w * w * 1001.0 * 0.125 == pytest.approx(6.0, rel=1e-14)
    nu, R, rho = 1e-3, 0.7, 1000.0
    r = np.linspace(0.0, R, 801)[1:]
    th = np.linspace(0.0, 2 * np.pi, 721)[:-1]
    rr, tt = np.meshgrid(r, th, indexing="ij")
    for n in (2, 3, 5):
        # the Hessian of phi = r^n cos(n theta) in polar form: |H|^2 = 2 n^2 (n - 1)^2 r^(2n-4)
        # follows from phi_rr, phi_r/r + phi_tt/r^2, (phi_t/r)_r; here evaluated directly
        phi_rr = n * (n - 1) * rr ** (n - 2) * np.cos(n * tt)
        phi_rt = -n * (n - 1) * rr ** (n - 2) * np.sin(n * tt)       # d/dr(phi_t / r)
        phi_tt = -phi_rr                                              # harmonic: trace 0
        e2 = phi_rr ** 2 + 2 * phi_rt ** 2 + phi_tt ** 2
        u2 = (n * rr ** (n - 1)) ** 2
        dA = np.gradient(r)[:, None] * rr * (2 * np.pi / len(th))
        D = 2 * rho * nu * np.sum(e2 * dA)
        K = 0.5 * rho * np.sum(u2 * dA)
        assert D / (4 * K) == pytest.approx(analysis.viscous_decay_2d(n, nu, R), rel=2e-3)
    n = 200
    assert analysis.viscous_decay_2d(n, nu, R) == pytest.approx(2 * nu * (n / R) ** 2, rel=1.0 / n)


def test_the_fit_recovers_a_damped_cosine() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 60.0, 0.1)
    x = 0.1 * np.exp(-0.008 * t) * np.cos(0.2189 * t + 0.05) + 0.003
    f = analysis.fit_damped_cosine(t, x + 1e-4 * rng.standard_normal(len(t)))
    assert f["omega"] == pytest.approx(0.2189, rel=1e-3)
    assert f["gamma"] == pytest.approx(0.008, rel=0.03)
    assert f["A"] == pytest.approx(0.1, rel=0.01) and f["B"] == pytest.approx(0.003, abs=1e-4)
    assert f["rel_rms"] < 2e-3
    assert f["periods"] == pytest.approx(t[-1] * 0.2189 / (2 * np.pi), rel=1e-3)
    with pytest.raises(ValueError):
        analysis.fit_damped_cosine(t, np.full(len(t), 1.0))


# ----------------------------------------------------------------------------- a coarse run
# dx = 0.1 (R/dx = 5), the wall ring 3 spacings thick, one period and a bit, one rank.
SETS = ("scene.dx=0.1", "wall.0.shape.r_outer=1.3", "time.t_end=30.0",
        'output.diagnostics=["conservation","drop"]', 'output.fields=["x","phase"]')
TIMEOUT = 600           # the run takes ~30 s on one rank of an idle machine
# The frequency: issue 16 asks for 2% of Lamb's; the resolution study (docs/validation.md,
# section 21, the scene's stress form) measured -3.1% at this spacing over [0, 30] and +1.0%
# at dx = 0.05 (+0.6% over [0, 60]), the fit over different windows of one run spreads by 1%:
# 4% bounds the method at this spacing. A fault in the stiffness or the inertia of 8% moves
# omega by 4%; half the surface tension moves it by 29%. Of the -3.1%, about +1.6% is the
# relaxation's pull, which depends on the number of steps (docs/validation.md, section 13.8:
# -4.6% with the relaxation off), so this band also pins the time step.
TOL_OMEGA = 0.04
# The decay: the theory's gamma = 2 n (n - 1) nu / R^2 is the small-viscosity limit (the
# potential flow's dissipation 2 mu int e:e), whose boundary-layer correction here is of order
# sqrt(2 nu / omega) / R = 0.2. The scene's stress form dissipates 2 mu e:e (physics/viscosity.py,
# StressViscosity); measured over [0, 30]: 0.94 of gamma at dx 0.1, 0.80 at dx 0.05 (the
# F_ab Laplacian alone: 0.51 and 0.42). The band [0.7, 1.2] holds the method and fails the
# Laplacian form, a viscosity halved (about 0.47) or doubled (about 1.9).
DECAY_BAND = (0.7, 1.2)
TOL_AREA = 0.005        # issue 16: the drop's area within 0.5%


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """The coarse run (tests/test_physics_ci.py's runner: it fails on a non-zero exit)."""
    runs = _Runs(tmp_path_factory.mktemp("drop"), ["run"], {"run": (str(SCENE), SETS)}, TIMEOUT)
    try:
        yield runs.get("run")
    finally:
        runs.close()


def _theory(run: Path) -> dict:
    """Lamb's frequency and the viscous decay from the run's own scene (``scene.toml``)."""
    cfg = config.load(run / "scene.toml")
    drop = cfg.regions[1].shape
    R, liq, gas = drop.radius, cfg.phases["liquid"], cfg.phases["gas"]
    return {"omega": analysis.lamb_frequency_2d(drop.mode, cfg.surface_tension.sigma, liq.rho,
                                                gas.rho, R),
            "gamma": analysis.viscous_decay_2d(drop.mode, liq.nu, R),
            "D0": analysis.mode2_deformation(drop.amplitude), "R": R}


def _series(run: Path) -> np.ndarray:
    return np.genfromtxt(run / "series.csv", delimiter=",", names=True)


def test_the_drop_oscillates_at_lambs_frequency(run_dir: Path) -> None:
    s, th = _series(run_dir), _theory(run_dir)
    assert s["t"][-1] == pytest.approx(30.0), "the run did not reach its end"
    assert s["deformation"][0] == pytest.approx(th["D0"], rel=0.01)   # the shape Lamb's refers to
    f = analysis.fit_damped_cosine(s["t"], s["deformation"], th["omega"])
    print("fit:", {k: round(v, 5) for k, v in f.items()}, "theory:", th)
    assert f["periods"] > 1.0 and f["rel_rms"] < 0.02       # one clean damped oscillation
    assert abs(f["omega"] / th["omega"] - 1.0) < TOL_OMEGA, (f["omega"], th["omega"])


def test_the_drop_decays_at_the_viscous_rate(run_dir: Path) -> None:
    s, th = _series(run_dir), _theory(run_dir)
    f = analysis.fit_damped_cosine(s["t"], s["deformation"], th["omega"])
    ratio = f["gamma"] / th["gamma"]
    assert DECAY_BAND[0] < ratio < DECAY_BAND[1], (f["gamma"], th["gamma"])


def test_the_drop_keeps_its_area_and_its_place(run_dir: Path) -> None:
    """The liquid's outline area within 0.5% of its start, no mixing, and the centroid at the
    centre (the scene is point-symmetric) within 1e-3 R."""
    s, th = _series(run_dir), _theory(run_dir)
    assert np.max(np.abs(s["liquid_area"] / s["liquid_area"][0] - 1.0)) < TOL_AREA
    assert np.max(s["mixing"]) == 0.0
    assert np.max(np.hypot(s["centroid_x"], s["centroid_y"])) < 1e-3 * th["R"]
