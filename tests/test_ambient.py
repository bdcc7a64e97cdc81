"""The ambient pressure's step form (``[ambient] form = "step"``): its values, its scene keys
and their one-line errors, the RP references across the step, the settling at ``p0``, and the
first-minimum measure (``analysis.first_minimum``)."""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cisph_par import analysis, config, rp
from cisph_par.errors import InputError
from cisph_par.physics.ambient import AmbientPressure, ambient_from_config

ROOT = Path(__file__).resolve().parent.parent
COLLAPSE = ROOT / "config" / "circular_collapse_100.toml"


def collapse_problem(p1: float = 40.0, t_step: float = 0.0, nu: float = 1e-3) -> rp.RPProblem:
    """circular_collapse_100's RP problem, with the step's level and time as given."""
    amb = AmbientPressure(20.0, form="step", p1=p1, t_step=t_step)
    return rp.RPProblem("rp_circular", 0.5, 1.5, 22.0, 1000.0, amb, S=1.0, nu_L=nu)


# ----------------------------------------------------------------------------- the form
def test_step_values_left_continuous_and_vectorized() -> None:
    a = AmbientPressure(20.0, form="step", p1=40.0, t_step=1.5)
    t = np.array([0.0, 1.0, 1.5, 1.5 + 1e-12, 3.0])
    assert a(t).tolist() == [20.0, 20.0, 20.0, 40.0, 40.0]
    assert [a.scalar(x) for x in t] == a(t).tolist()
    assert a.frequency is None and a.levels == (20.0, 40.0) and a.is_step
    # the pre-step level is what the gas settles against; the sine's constant_at is P(t)
    assert a.constant_at(0.0) == AmbientPressure(20.0)
    assert AmbientPressure(20.0, 1.0, 30.0).constant_at(7.5) == AmbientPressure(21.0)
    # at t_step = 0 the value at 0 is p0 and everything after is p1
    b = AmbientPressure(20.0, form="step", p1=40.0)
    assert b.scalar(0.0) == 20.0 and b.scalar(1e-300) == 40.0


def test_step_segments_cut_at_the_step() -> None:
    a = AmbientPressure(20.0, form="step", p1=40.0, t_step=1.5)
    seg = a.segments(4.0)
    assert [(s0, s1) for s0, s1, _ in seg] == [(0.0, 1.5), (1.5, 4.0)]
    # each piece is the constant of its side, at both of its ends
    assert [f(s0) for s0, _, f in seg] == [20.0, 40.0] and [f(s1) for _, s1, f in seg] == [20.0, 40.0]
    assert [(s0, s1, f(0.0)) for s0, s1, f in AmbientPressure(20.0, form="step", p1=40.0).segments(4.0)] \
        == [(0.0, 4.0, 40.0)]
    assert [(s0, s1, f(4.0)) for s0, s1, f in a.segments(1.0)] == [(0.0, 1.0, 20.0)]
    assert len(AmbientPressure(20.0, 1.0, 30.0).segments(4.0)) == 1


def test_form_checks() -> None:
    with pytest.raises(ValueError):
        AmbientPressure(20.0, form="ramp")
    with pytest.raises(ValueError):
        AmbientPressure(20.0, form="step")                        # no p1
    with pytest.raises(ValueError):
        AmbientPressure(20.0, 1.0, 30.0, form="step", p1=40.0)    # a step with an amplitude
    with pytest.raises(ValueError):
        AmbientPressure(20.0, p1=40.0)                            # a sine with p1


# ----------------------------------------------------------------------------- scene keys
def raw() -> dict:
    return tomllib.loads(COLLAPSE.read_text())


def test_collapse_scene_reads_the_step() -> None:
    cfg = config.load(COLLAPSE)
    amb = ambient_from_config(cfg.ambient)
    assert amb == AmbientPressure(20.0, form="step", p1=40.0, t_step=0.0)
    assert rp.problem_from_config(cfg).p_inf == amb
    # the other scenes keep the sine (the default form)
    sine = config.load(ROOT / "config" / "circular_rp_100.toml")
    assert ambient_from_config(sine.ambient) == AmbientPressure(20.0, 1.0, 30.0)


@pytest.mark.parametrize("edit,match", [
    ({"amplitude": 1.0}, r"^ambient\.amplitude: a key of ambient\.form = 'sine', not of 'step'$"),
    ({"period": 30.0}, r"^ambient\.period: a key of ambient\.form = 'sine', not of 'step'$"),
    ({"p1": -1.0}, r"^ambient\.p1: must be >= 0, got -1\.0$"),
    ({"p0": -20.0}, r"^ambient\.p0: must be >= 0, got -20\.0$"),
    ({"p1": math.inf}, r"^ambient\.p1: must be finite, got inf$"),
    ({"p1": math.nan}, r"^ambient\.p1: must be finite, got nan$"),
    ({"t_step": -0.5}, r"^ambient\.t_step: must be >= 0, got -0\.5$"),
    ({"t_step": "soon"}, r"^ambient\.t_step: must be a number, got a string 'soon'$"),
    ({"form": "ramp"}, r"^ambient\.form: must be one of sine, step, got 'ramp'$"),
    ({"form": 2}, r"^ambient\.form: must be a string, got an integer 2$"),
    ({"t_zero": 1.0}, r"^ambient\.t_zero: unknown key$"),
])
def test_step_key_errors(edit: dict, match: str) -> None:
    r = raw()
    r["ambient"].update(edit)
    with pytest.raises(InputError, match=match):
        config.from_dict(r)


def test_step_needs_p1_and_sine_refuses_step_keys() -> None:
    r = raw()
    del r["ambient"]["p1"]
    with pytest.raises(InputError, match=r"^ambient\.p1: required key is missing$"):
        config.from_dict(r)
    for key in ("p1", "t_step"):
        r = raw()
        r["ambient"] = {"p0": 20.0, key: 1.0}
        with pytest.raises(InputError, match=rf"^ambient\.{key}: a key of ambient\.form = 'step', not of 'sine'$"):
            config.from_dict(r)


# ----------------------------------------------------------------------------- RP across the step
def first_min(sol: rp.RPSolution) -> tuple[float, float]:
    return analysis.first_minimum(sol.t, sol.R)


def test_rp_default_step_resolves_the_collapse() -> None:
    """RK4 at the default step against DOP853 (rtol 1e-12), both cut at the step: the first
    minimum agrees to 1e-9 in radius and 1e-6 in time (the parabola through samples 2e-3 apart
    limits the time), for the scene's step and a stronger one (5 p0)."""
    for p1 in (40.0, 100.0):
        problem = collapse_problem(p1)
        dt = rp._default_dt(problem)
        assert dt <= rp.step_period(problem) / 2000.0 * (1 + 1e-12)
        num = rp.solve(problem, 12.0)
        ref = rp.solve(problem, 12.0, method="adaptive")
        assert np.max(np.abs(num.R - ref.R)) < 1e-9
        (tn, Rn), (tr, Rr) = first_min(num), first_min(ref)
        assert abs(Rn - Rr) < 1e-9 and abs(tn - tr) < 1e-6, (p1, tn, tr, Rn, Rr)
        assert num.P_inf[0] == 20.0 and np.all(num.P_inf[1:] == p1)


def test_rp_fourth_order_across_a_step_inside_the_run() -> None:
    """A step at t = 1.234 (off every uniform grid used): the pieces keep RK4's order."""
    problem = collapse_problem(30.0, t_step=1.234)
    errs = []
    for dt in (0.2, 0.1, 0.05):
        num = rp.solve(problem, 8.0, dt)
        assert 1.234 in num.t
        ref = rp.solve(problem, 8.0, dt, method="adaptive")
        np.testing.assert_allclose(num.t, ref.t, rtol=0, atol=1e-12)
        errs.append(float(np.max(np.abs(num.R - ref.R))))
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.8 < p < 4.2 for p in orders), (errs, orders)


def test_turning_and_equilibrium_radii() -> None:
    """Inviscid: the collapse turns where the energy at p1 equals its start (rp.turning_radius),
    which the integrated first minimum matches; the equilibrium is Young-Laplace at p1; the
    energy at p1 is conserved from the step on."""
    problem = collapse_problem(nu=0.0)
    Re = rp.equilibrium_radius(problem, 40.0)
    assert 22.0 * (0.5 / Re) ** 2 == pytest.approx(40.0 + 1.0 / Re, rel=1e-12)
    Rt = rp.turning_radius(problem, 40.0)
    sol = rp.solve(problem, 6.0)
    assert first_min(sol)[1] == pytest.approx(Rt, rel=1e-8)
    after = dataclasses.replace(problem, p_inf=AmbientPressure(40.0))
    E = rp.energy(after, sol.R, sol.dRdt)
    assert np.max(np.abs(E - E[0])) < 1e-9 * abs(rp.energy(after, Rt, 0.0) - rp.energy(after, Re, 0.0))


# ----------------------------------------------------------------------------- the run side
def test_settling_sees_p0_and_the_run_p1() -> None:
    """The gas settles against the pre-step level: after a short settling at dx 0.1 the liquid
    under the free surface is at p0 = 20 (the liquid held, the PPE solved), not at p1 = 40; the
    forcing is back for the run."""
    from mpi4py import MPI
    from cisph_par.integrator import Simulation
    from cisph_par import LIQUID

    r = raw()
    r["scene"]["dx"] = 0.1
    r["time"]["settle"] = 0.2
    sim = Simulation(config.from_dict(r), MPI.COMM_SELF, [])
    n = sim.parts.n_owned
    x, p = sim.parts.x[:n], sim.parts.p[:n]
    outer = (sim.parts.phase[:n] == LIQUID) & (np.hypot(x[:, 0], x[:, 1]) > 1.4)
    assert sim.settle_steps > 0 and outer.any()
    assert np.all(np.abs(p[outer] - 20.0) < 2.0), p[outer]
    assert sim.p_inf.scalar(0.0) == 20.0 and sim.p_inf.scalar(1e-3) == 40.0


def test_first_minimum_parabola_and_wiggles() -> None:
    t = np.arange(0.0, 10.0, 0.5)
    x = 1.0 - 0.5 * np.sin(0.7 * t)                       # minimum at pi/1.4
    tm, xm = analysis.first_minimum(t, x)
    assert tm == pytest.approx(math.pi / 1.4, abs=2e-3) and xm == pytest.approx(0.5, abs=1e-3)
    # a wiggle on the way down is not the minimum
    y = x.copy()
    y[2] += 0.02
    assert analysis.first_minimum(t, y)[0] == pytest.approx(tm)
    # a series that stops at its minimum, or never turns, has none
    assert math.isnan(analysis.first_minimum(t[:6], x[:6])[0])
    assert math.isnan(analysis.first_minimum(t, 1.0 - 0.01 * t)[0])
    e = analysis.first_minimum_errors(t, 1.0 - 0.51 * np.sin(0.7 * t), t, x)
    assert e["e_Rmin"] == pytest.approx(0.49 / 0.5 - 1.0, abs=2e-3)
    assert e["e_Rmin_exc"] == pytest.approx(-0.01 / 0.5, abs=2e-3)
    assert abs(e["e_tmin"]) < 1e-3
