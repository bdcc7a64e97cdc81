"""Rayleigh–Plesset references: RK4 order, linear frequencies, energy, the paper's planar case."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional

import numpy as np
import pytest

from cisph_par.analysis import crossing_frequency
from cisph_par import rp
from cisph_par.errors import InputError

DIM = {"rp_planar": 1, "rp_circular": 2, "rp_spherical": 3, "rp_spherical_shell": 3}


def make(model: str, *, amplitude: float = 0.0, nu: float = 0.0, S: float = 0.1,
         R_init: float = 1.05, period_factor: float = 2.7) -> tuple[rp.RPProblem, float]:
    """A unit problem in equilibrium at R0 = 1 (``P_B0 = p0 + (d-1) S/R0``), and its natural period."""
    S = 0.0 if model == "rp_planar" else S
    p_b0 = 1.0 + (DIM[model] - 1) * S
    base = rp.RPProblem(model, 1.0, 2.0, p_b0, 1.0, rp.AmbientPressure(1.0), S=S, nu_L=nu, R_init=R_init)
    T = 1.0 / rp.natural_frequency(base, damped=False)
    if amplitude:
        base = rp.RPProblem(model, 1.0, 2.0, p_b0, 1.0, rp.AmbientPressure(1.0, amplitude, period_factor * T),
                            S=S, nu_L=nu, R_init=R_init)
    return base, T


@pytest.mark.parametrize("model", rp.MODELS)
def test_rk4_fourth_order(model: str) -> None:
    # Forced, viscous where the model has viscosity, 5% off equilibrium: every term is exercised.
    problem, T = make(model, amplitude=0.1, nu=0.0 if model == "rp_planar" else 0.01)
    errs = []
    for n in (20, 40, 80):
        num = rp.solve(problem, 3 * T, T / n)
        ref = rp.solve(problem, 3 * T, T / n, method="adaptive")
        np.testing.assert_allclose(num.t, ref.t, rtol=0, atol=1e-12)
        errs.append(float(np.max(np.abs(num.R - ref.R))))
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    print(f"{model}: max|R_rk4 - R_dop853| = {errs}, orders {orders}")
    assert all(3.85 < p < 4.15 for p in orders), orders


@pytest.mark.parametrize("model,nu", [("rp_planar", 0.0), ("rp_circular", 0.0), ("rp_spherical", 0.0),
                                      ("rp_spherical_shell", 0.0), ("rp_circular", 0.02),
                                      ("rp_spherical", 0.02), ("rp_spherical_shell", 0.02)])
def test_free_oscillation_frequency(model: str, nu: float) -> None:
    # 1e-4 perturbation: the amplitude-dependent frequency shift is O(1e-8), far below 1e-3.
    problem, T = make(model, nu=nu, R_init=1.0 + 1e-4)
    sol = rp.solve(problem, 10 * T, T / 200)
    f_num, _ = crossing_frequency(sol.t, sol.R - problem.R0)
    f_lin = rp.natural_frequency(problem)
    rel = abs(f_num / f_lin - 1.0)
    print(f"{model} nu={nu}: f_linear = {f_lin:.8g}, f_measured = {f_num:.8g}, rel. error {rel:.2e}")
    assert rel < 1e-3


def test_natural_frequency_formulas() -> None:
    amb = rp.AmbientPressure(20.0)
    planar = rp.RPProblem("rp_planar", 2.5, 6.0, 20.0, 1000.0, amb)
    assert rp.natural_frequency(planar) == pytest.approx(math.sqrt(20.0 / (1000 * 3.5 * 2.5)) / (2 * math.pi),
                                                         rel=1e-14)  # eq. 21
    circ = rp.RPProblem("rp_circular", 1.0, 3.0, 21.0, 1000.0, amb, S=1.0)
    w2 = (2 * 21.0 - 1.0) / (1000.0 * math.log(3.0))
    assert rp.natural_frequency(circ) == pytest.approx(math.sqrt(w2) / (2 * math.pi), rel=1e-14)
    # Without tension the circular value is the paper's eq. 25 (eq. 26 with the log the right way up).
    circ0 = rp.RPProblem("rp_circular", 1.0, 3.0, 20.0, 1000.0, amb)
    assert rp.natural_frequency(circ0) == pytest.approx(
        math.sqrt(2 * 20.0 / (1000.0 * math.log(3.0))) / (2 * math.pi), rel=1e-14)
    sph = rp.RPProblem("rp_spherical", 1e-3, None, 1e5, 1000.0, rp.AmbientPressure(1e5))
    # Minnaert with an isothermal gas (exponent 1): 2.76 kHz for a 1 mm bubble in water at 1 bar.
    assert rp.natural_frequency(sph) == pytest.approx(math.sqrt(3e5 / 1e3) / (2 * math.pi * 1e-3), rel=1e-14)


def test_gas_inertia_frequency_tends_to_eq21() -> None:
    R0, H, rho_L, P_B0 = 2.5, 3.5, 1000.0, 20.0
    f21 = rp.natural_frequency(rp.RPProblem("rp_planar", R0, R0 + H, P_B0, rho_L, rp.AmbientPressure(P_B0)))
    gaps = []
    for ratio in (10.0, 100.0, 1e3, 1e4, 1e6):
        rho_g = rho_L / ratio
        c = math.sqrt(P_B0 / rho_g)
        f = rp.planar_gas_inertia_frequency(R0, H, rho_L, rho_g, c)
        x, mu = 2 * math.pi * f * R0 / c, rho_g * R0 / (rho_L * H)
        assert x * math.tan(x) == pytest.approx(mu, rel=1e-12)
        gaps.append(1.0 - f / f21)
        # x tan x = x^2 + x^4/3 + ...: f/f21 = 1 - mu/6 + O(mu^2).
        assert gaps[-1] == pytest.approx(mu / 6.0, rel=0.02)
        print(f"ratio {ratio:g}: mu = {mu:.3e}, f_gas = {f:.8g}, eq.21 {f21:.8g}, 1 - f/f21 = {gaps[-1]:.3e}")
    assert all(a > b > 0 for a, b in zip(gaps, gaps[1:]))
    assert gaps[-1] < 1e-6


@pytest.mark.parametrize("model", rp.MODELS)
def test_energy_conserved_unforced_inviscid(model: str) -> None:
    # 20% off equilibrium, with tension where the model has it: the nonlinear terms matter.
    problem, T = make(model, R_init=1.2, S=0.1)
    sol = rp.solve(problem, 10 * T, T / 1000)
    E = rp.energy(problem, sol.R, sol.dRdt)
    drift = float(np.max(np.abs(E - E[0])) / abs(E[0]))
    print(f"{model}: E0 = {E[0]:.6g}, max |E - E0| / E0 over 10 periods = {drift:.2e}")
    assert drift < 1e-8
    # The check has teeth: viscosity (not in E) makes E fall visibly.
    if model != "rp_planar":
        visc = dataclasses.replace(problem, nu_L=0.01)
        sv = rp.solve(visc, 2 * T, T / 200)
        assert rp.energy(visc, sv.R[-1], sv.dRdt[-1]) < 0.9 * E[0]


def test_paper_planar_extremes() -> None:
    problem = rp.RPProblem("rp_planar", 2.5, 6.0, 20.0, 1000.0, rp.AmbientPressure(20.0, 1.5, 70.0))
    num = rp.solve(problem, 140.0)
    ref = rp.solve(problem, 140.0, method="adaptive")
    ext = {}
    for name in ("R", "P_B"):
        a, b = getattr(num, name), getattr(ref, name)
        ext[name] = (a.min(), a.max())
        print(f"paper planar, t in [0, 140]: {name} min {a.min():.10f} (t = {num.t[a.argmin()]:.3f}), "
              f"max {a.max():.10f} (t = {num.t[a.argmax()]:.3f}); DOP853 min {b.min():.10f} max {b.max():.10f}")
        assert a.min() == pytest.approx(b.min(), rel=1e-10)
        assert a.max() == pytest.approx(b.max(), rel=1e-10)
        # The sampled extremes are within the grid's reach of the true ones (dense output).
        fine = np.linspace(0.0, 140.0, 200001)
        truth = ref.dense(fine)[0] if name == "R" else problem.P_B0 * problem.R0 / ref.dense(fine)[0]
        assert a.min() == pytest.approx(truth.min(), rel=1e-6)
        assert a.max() == pytest.approx(truth.max(), rel=1e-6)
    # Pinned (regression): isothermal planar gas, P_B = 50 / R.
    assert ext["R"][0] == pytest.approx(2.32827, abs=2e-5) and ext["R"][1] == pytest.approx(2.71455, abs=2e-5)
    assert ext["P_B"][0] == pytest.approx(50.0 / ext["R"][1], rel=1e-12)
    assert num.P_inf[0] == 20.0 and num.P_B[0] == 20.0 and num.t[-1] == 140.0


def test_solve_and_problem_checks() -> None:
    amb = rp.AmbientPressure(1.0, 0.5, 4.0)
    assert amb(1.0) == pytest.approx(1.5)
    np.testing.assert_allclose(amb(np.array([0.0, 3.0])), [1.0, 0.5], atol=1e-15)
    assert rp.AmbientPressure(2.0)(np.zeros(3)).tolist() == [2.0, 2.0, 2.0]
    with pytest.raises(InputError):
        rp.RPProblem("rp_planar", 2.5, None, 20.0, 1000.0, amb)
    with pytest.raises(InputError):
        rp.RPProblem("rp_bogus", 2.5, 6.0, 20.0, 1000.0, amb)
    p = rp.RPProblem("rp_spherical", 1.0, None, 1.0, 1.0, rp.AmbientPressure(1.0))
    with pytest.raises(ValueError):
        rp.solve(p, 1.0, method="euler")
    # A bubble at equilibrium stays there.
    s = rp.solve(p, 5.0, 0.01)
    assert np.max(np.abs(s.R - 1.0)) < 1e-14


SCENE = """
[scene]
name = "t_circ"
dim = 2
dx = 0.1
[domain]
lower = [-3.0, -3.0]
upper = [3.0, 3.0]
[[region]]
phase = "gas"
shape = {{ type = "circle", center = [0.0, 0.0], radius = 1.0 }}
[[region]]
phase = "liquid"
shape = {{ type = "annulus", center = [0.0, 0.0], r_inner = 1.0, r_outer = 3.0 }}
[phase.liquid]
model = "incompressible"
rho = 1000.0
nu = 0.001
[phase.gas]
model = "isothermal"
rho = 100.0
c = {c}
[surface_tension]
sigma = 1.0
[ambient]
p0 = 20.0
amplitude = 1.0
period = 30.0
[time]
t_end = 60.0
[reference]
model = "{model}"
R0 = 1.0
R_inf = 3.0
window = [0.0, 30.0]
"""


def test_problem_from_config_and_cmd_rp(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from cisph_par import config
    from cisph_par.validate import cmd_rp

    path = tmp_path / "s.toml"
    path.write_text(SCENE.format(c=math.sqrt(21.0 / 100.0), model="rp_circular"))
    cfg = config.load(path)
    p = rp.problem_from_config(cfg)
    assert (p.model, p.R0, p.R_inf0, p.rho_L, p.S, p.nu_L) == ("rp_circular", 1.0, 3.0, 1000.0, 1.0, 0.001)
    assert p.P_B0 == pytest.approx(21.0)  # rho_g c^2 = P_inf(0) + S/R0: equilibrium
    assert p.p_inf == rp.AmbientPressure(20.0, 1.0, 30.0)
    assert cmd_rp(cfg, tmp_path / "out") == 0
    data = np.genfromtxt(tmp_path / "out" / "rp.csv", delimiter=",", names=True)
    assert data.dtype.names == ("t", "R", "P_B", "P_inf", "dRdt")
    assert data["t"][0] == 0.0 and data["t"][-1] == pytest.approx(60.0, rel=1e-15)
    np.testing.assert_allclose(data["P_B"], 21.0 * data["R"] ** -2, rtol=1e-14)
    np.testing.assert_allclose(data["P_inf"], 20.0 + np.sin(2 * np.pi * data["t"] / 30.0), rtol=1e-14)
    assert (tmp_path / "out" / "rp.png").stat().st_size > 1000
    assert "rp t_circ (rp_circular)" in capsys.readouterr().out
    path.write_text(SCENE.format(c=1.0, model="none"))
    assert rp.problem_from_config(config.load(path)) is None
    with pytest.raises(InputError):
        cmd_rp(config.load(path), tmp_path / "none")


# --- planar RP under gravity -------------------------------------------------------------------

GRAVITY_SCENE = Path(__file__).resolve().parent.parent / "config" / "planar_rp_gravity_1000.toml"


def planar_g(g: float, *, c2: float = 1.0, amplitude: float = 0.0, R_init: Optional[float] = None,
             P_B0: Optional[float] = None) -> rp.RPProblem:
    """Unit slab (R0 = 1, H = 1, rho_L = 1, p0 = 1, natural period 2 pi) under gravity ``g``, in
    equilibrium (``P_B0 = p0 + rho_L H g``) unless ``P_B0`` is given; forcing period 20."""
    amb = rp.AmbientPressure(1.0, amplitude, 20.0) if amplitude else rp.AmbientPressure(1.0)
    return rp.RPProblem("rp_planar", 1.0, 2.0, 1.0 + g if P_B0 is None else P_B0, 1.0, amb,
                        R_init=R_init, g=g, c2=c2)


def test_planar_gravity_tends_to_no_gravity() -> None:
    # Forced and 5% off equilibrium, over two forcing periods; same P_B0 for both, so the
    # difference is the physics' O(g) (both the weight rho_L H g and g R0/c^2 are 1e-9 here).
    base = planar_g(0.0, amplitude=0.1, R_init=1.05, P_B0=1.0)
    a = rp.solve(base, 40.0, method="adaptive")
    diffs = {}
    for g in (1e-9, 1e-10):
        b = rp.solve(dataclasses.replace(base, g=g), 40.0, method="adaptive")
        for name in ("R", "P_B"):
            diffs[g, name] = float(np.max(np.abs(getattr(b, name) / getattr(a, name) - 1.0)))
            print(f"g = {g:g} vs g = 0: max relative difference in {name} = {diffs[g, name]:.2e}")
    for name in ("R", "P_B"):
        assert diffs[1e-9, name] < 1e-8
        assert diffs[1e-9, name] / diffs[1e-10, name] == pytest.approx(10.0, rel=0.01)  # linear in g
    weak = dataclasses.replace(base, g=1e-9)
    R = np.linspace(0.5, 2.0, 7)
    np.testing.assert_allclose(rp.gas_top_pressure(weak, R), base.P_B0 * base.R0 / R, rtol=1e-8)
    assert rp.natural_frequency(weak) == pytest.approx(rp.natural_frequency(base), rel=1e-8)


def test_planar_gravity_equilibrium_at_rest() -> None:
    # The shipped scene: P_B0 = rho_g c^2 at the gas's top = p0 + rho_L H g = 22.
    from cisph_par import config
    problem = rp.problem_from_config(config.load(GRAVITY_SCENE))
    H = problem.R_inf0 - problem.R0
    assert problem.g == pytest.approx(2.0 / 3500.0, rel=1e-15) and problem.c2 == pytest.approx(20.0, rel=1e-14)
    assert problem.P_B0 == pytest.approx(problem.p_inf.p0 + problem.rho_L * H * problem.g, rel=1e-14)
    assert problem.P_B0 == pytest.approx(22.0, rel=1e-14)
    still = dataclasses.replace(problem, p_inf=rp.AmbientPressure(problem.p_inf.p0))
    T = 1.0 / rp.natural_frequency(still)
    for method in ("rk4", "adaptive"):
        sol = rp.solve(still, T, method=method)
        drift = float(np.max(np.abs(sol.R / problem.R0 - 1.0)))
        print(f"{method}: at equilibrium under gravity, max |R/R0 - 1| over a period = {drift:.1e}")
        assert drift < 1e-10


def test_planar_gravity_frequency_matches_linearisation() -> None:
    g, c2 = 0.5, 1.0                      # a R0 = g R0 / c^2 = 0.5: the stratification matters
    eps = 1e-4
    problem = planar_g(g, c2=c2, R_init=1.0 + eps)
    R0, H, rho, P_B0 = problem.R0, problem.R_inf0 - problem.R0, problem.rho_L, problem.P_B0
    # By hand: P_top(R) = M_g g / (exp(g R/c^2) - 1), M_g = P_B0 (exp(g R0/c^2) - 1) / g, so
    # dP_top/dR = -M_g g (g/c^2) exp(g R/c^2) / (exp(g R/c^2) - 1)^2 and, the weight being
    # constant, omega^2 = -(dP_top/dR at R0) / (rho_L H).
    a = g / c2
    M_g = P_B0 * (math.exp(a * R0) - 1.0) / g
    dP_dR = -M_g * g * a * math.exp(a * R0) / (math.exp(a * R0) - 1.0) ** 2
    f_hand = math.sqrt(-dP_dR / (rho * H)) / (2 * math.pi)
    assert rp.natural_frequency(problem) == pytest.approx(f_hand, rel=1e-12)
    f_no_g = math.sqrt(P_B0 / (rho * H * R0)) / (2 * math.pi)   # eq. 21 with the same P_B0
    assert abs(f_hand / f_no_g - 1.0) > 0.1                       # the test can tell them apart
    T = 1.0 / f_hand
    sol = rp.solve(problem, 10 * T, T / 200, method="adaptive")
    f_num, n = crossing_frequency(sol.t, sol.R - R0)
    rel = abs(f_num / f_hand - 1.0)
    print(f"gravity a R0 = {a * R0}: f_linear = {f_hand:.10g} (eq. 21: {f_no_g:.6g}), "
          f"f_measured = {f_num:.10g} over {n} periods, rel. error {rel:.2e}")
    assert n >= 9 and rel < 1e-4


@pytest.mark.parametrize("R", [0.6, 1.0, 1.7])
def test_planar_gravity_gas_column(R: float) -> None:
    problem = planar_g(0.5, c2=0.8, P_B0=1.3)
    c2 = problem.c2
    M_g = rp.gas_column_mass(problem)
    # Gauss–Legendre on [0, R]: exact to rounding for exp over a few scale heights.
    xg, wg = np.polynomial.legendre.leggauss(40)
    y, w = 0.5 * R * (xg + 1.0), 0.5 * R * wg
    p = rp.gas_column_pressure(problem, R, y)
    mean = float(np.sum(w * p)) / R
    assert M_g * c2 / R == pytest.approx(mean, rel=1e-10)                 # P_B: the column's mean
    assert float(rp.bubble_pressure(problem, R)) == pytest.approx(mean, rel=1e-10)
    assert float(np.sum(w * p)) / c2 == pytest.approx(M_g, rel=1e-10)       # the mass is conserved
    # hydrostatic: dp/dy = -rho g = -(p/c^2) g, and the top holds P_top
    assert float(rp.gas_column_pressure(problem, R, R)) == pytest.approx(float(rp.gas_top_pressure(problem, R)),
                                                                        rel=1e-15)
    assert float(rp.gas_top_pressure(problem, problem.R0)) == pytest.approx(problem.P_B0, rel=1e-14)


def test_planar_gravity_refusals(tmp_path: Path) -> None:
    from cisph_par import config
    amb = rp.AmbientPressure(1.0)
    with pytest.raises(InputError, match="physics.gravity"):
        rp.RPProblem("rp_circular", 1.0, 2.0, 1.0, 1.0, amb, g=1.0, c2=1.0)
    with pytest.raises(InputError):
        rp.RPProblem("rp_planar", 1.0, 2.0, 1.0, 1.0, amb, g=-1.0, c2=1.0)
    with pytest.raises(ValueError, match="gravity"):
        rp.energy(planar_g(0.5), 1.0, 0.0)
    for bad in ("[0.1, -1.0]", "[0.0, 1.0]"):               # across the slab; away from the floor
        with pytest.raises(InputError, match="physics.gravity"):   # refused as the scene loads
            config.load(GRAVITY_SCENE, (f"physics.gravity={bad}",))
    assert rp.problem_from_config(config.load(GRAVITY_SCENE, ("physics.gravity=[0.0, 0.0]",))).g == 0.0
    path = tmp_path / "s.toml"
    path.write_text(SCENE.format(c=math.sqrt(21.0 / 100.0), model="rp_circular"))
    with pytest.raises(InputError, match="physics.gravity"):
        config.load(path, ("physics.gravity=[0.0, -1.0]",))
