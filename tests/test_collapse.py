"""A collapse in CI: the circular bubble at 100:1 under a step of the ambient pressure
(``config/circular_collapse_100.toml``), coarse, on 1 rank, against circular RP.

The scene steps ``p0 = 20 -> 2 p0``; the method does not hold that collapse at any spacing
(docs/validation.md, section 19: the liquid's interface ring runs ahead of continuity and the
gas parts from the liquid once ``R`` falls below about 0.67 ``R0``). What it holds is tested
here: the same scene with the step to ``1.25 p0`` (``ambient.p1 = 25``), ``dx = 0.1``, to
``t = 8.5``, past the first minimum (RP: ``R = 0.402`` at ``t = 6.76``). Its first minimum
radius and time must be within issue 16's 3% of RP's (measured: -0.1% and +0.6%; at
``dx = 0.05`` -1.2% and -0.9%, so 3% is the criterion, not a fit to this run). A planted fault
fails it: a step that stays at ``p0`` makes no minimum at all, and dropped surface tension
moves RP's own minimum by 9% in radius and 5% in time.

The reference is ``cisph_par.rp`` integrated from the run's own ``scene.toml``; the series'
``P_inf`` column is checked against the scene's numbers directly, so a fault in the step form
that both the run and the reference share is caught there.
"""
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_physics_ci import _Runs

from cisph_par import analysis, config, rp

SCENE = "config/circular_collapse_100.toml"
SETS = ("scene.dx=0.1", "ambient.p1=25.0", "time.t_end=8.5")
TOL_MIN = 0.03          # issue 16: the first minimum radius and its time within 3% of RP
TIMEOUT = 300           # the run takes ~16 s on one rank


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """The coarse run (tests/test_physics_ci.py's runner: it fails on a non-zero exit)."""
    runs = _Runs(tmp_path_factory.mktemp("collapse"), ["run"], {"run": (SCENE, SETS)}, TIMEOUT)
    try:
        yield runs.get("run")
    finally:
        runs.close()


def series(run: Path) -> np.ndarray:
    return np.genfromtxt(run / "series.csv", delimiter=",", names=True)


def test_the_run_applies_the_step(run_dir: Path) -> None:
    """``P_inf`` is p0 at t = 0 (the settled start) and p1 at every later row: the scene's
    numbers, not the code's ambient object."""
    amb = tomllib.loads((run_dir / "scene.toml").read_text())["ambient"]
    s = series(run_dir)
    assert s["t"][0] == 0.0 and s["P_inf"][0] == float(amb["p0"])
    assert np.all(s["P_inf"][1:] == float(amb["p1"])) and float(amb["p1"]) == 25.0


def test_first_minimum_follows_rp(run_dir: Path) -> None:
    s = series(run_dir)
    assert s["t"][-1] == pytest.approx(8.5), "the run did not reach its end"
    problem = rp.problem_from_config(config.load(run_dir / "scene.toml"))
    ref = rp.solve(problem, float(s["t"][-1]))
    e = analysis.first_minimum_errors(s["t"], s["R"], ref.t, ref.R)
    print("first minimum:", {k: round(v, 5) for k, v in e.items()})
    # the reference collapses and turns inside the run (a step that never came would not)
    assert math.isfinite(e["t_min_ref"]) and e["R_min_ref"] < 0.9 * problem.R0
    assert math.isfinite(e["t_min_run"]), "the run shows no first minimum"
    assert abs(e["e_Rmin"]) <= TOL_MIN and abs(e["e_tmin"]) <= TOL_MIN, e
