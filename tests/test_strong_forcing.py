"""Strong forcing in CI (issue 16, case 3): coarse runs of the strong-forcing scenes against
Rayleigh-Plesset, on 1 rank, over the first forcing period.

- ``config/planar_rp_strong_10.toml`` (the planar bubble under ``P_inf = 20 + 10 sin(2 pi t /
  70)``, half of p0; RP takes R from 2.5 down to 1.48 and up to 3.31 in the first period), at
  its own ``dx = 0.1``, ``t`` in ``[0, 70]``: ``e_R``, ``e_P`` at most issue 16's 0.05, no
  mixing at any output;
- ``config/circular_rp_strong_10.toml`` (the circular bubble under ``P_inf = 20 + 5.2 sin(2 pi
  t / 30)``; RP's R swings to 0.82 and 1.20 R0 in the first period) at ``dx = 0.1`` with the
  wider kernel ``scene.h_factor = 1.6`` (the default kernel is 6-7% off RP on this scene at
  ``dx = 0.05``, docs/validation.md, section 20), ``t`` in ``[0, 30]``: ``e_R``, ``e_P`` at most
  issue 16's 0.05, no mixing;
- in both, the ambient the run applied is the scene's, the liquid volume drift stays within
  TOL_DRIFT (planar: the liquid area's own sampling bound; circular: 1% of the area, see
  there), and the reference really is strong.

The reference is integrated HERE (scipy DOP853) from the SHIPPED scene file, not from the run's
``scene.toml``: a run that applied another forcing, or lost a term, than the scene states fails
against it. The code's ``summary.json`` errors (its own ``cisph_par.rp``, from the run's
``scene.toml``) must agree with the test's.

The two runs start together when the first test asks for one (on 2 cores they overlap: ~28 s
each, the file 28-38 s).
"""
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

# name -> (scene file, overrides). The overrides change the resolution, the kernel and the end
# time, never the physics the reference is integrated from.
from test_physics_ci import _Runs as _CIRuns  # noqa: E402
from test_physics_ci import ambient, rel_error, sampling_bound, series_of, theory  # noqa: E402

RUNS = {
    "planar_strong_10": ("config/planar_rp_strong_10.toml", ("time.t_end=70",)),
    "circular_strong_10": ("config/circular_rp_strong_10.toml",
                           ("scene.dx=0.1", "scene.h_factor=1.6", "time.t_end=30")),
}
TIMEOUT = 600           # per run, seconds

TOL_PLANAR = 0.05       # issue 16: e_R, e_P over the first period; measured 0.011 / 0.014 at dx 0.1
                        # (10:1; 0.004 / 0.007 at 100:1, 0.004 / 0.004 at 1000:1, docs/validation.md sec. 20)
TOL_CIRCULAR = 0.05     # issue 16, with h_factor 1.6: measured 0.031 / 0.027 here, 0.031 / 0.026
                        # at dx 0.05 (the default kernel: 0.069 / 0.062 at dx 0.05)
# |liquid_volume_drift|: the liquid area's sampling bound (as tests/test_physics_ci.py: a sample
# of spacing dx/4 next to the outline errs by up to s^2/(8 h) per unit length, twice that on a
# moving outline), rounded up: planar, two surfaces of width 1 on a slab of 3.5 (6.9e-4).
# circular: under this forcing the liquid's outline area follows the compression beyond its
# sampling bound (2.4e-3): the liquid's interface ring runs ahead of continuity, as in the
# collapse of docs/validation.md, section 19, milder; the bound is 1% of the liquid's area, the
# drift at which that collapse's interface broke up (1.0e-2 at dx 0.1, section 19)
TOL_DRIFT = {"planar": 1e-3, "circular": 1e-2}
assert TOL_DRIFT["planar"] > sampling_bound(2.0, 3.5)


# ------------------------------------------------------------------------------- the runs
class _Runs(_CIRuns):
    """tests/test_physics_ci.py's: all the runs started at once, ``get(name)`` waits for one."""

    def __init__(self, base: Path, names):
        super().__init__(base, names, RUNS, TIMEOUT)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    r = _Runs(tmp_path_factory.mktemp("strong_forcing"), sorted(RUNS))
    yield r
    r.close()


@pytest.fixture(scope="module")
def run_planar(runs):
    return runs.get("planar_strong_10")


@pytest.fixture(scope="module")
def run_circular(runs):
    return runs.get("circular_strong_10")


# ------------------------------------------------------------------------------- theory
def shipped_scene(name: str) -> dict:
    """The scene file as shipped (the physics the run must reproduce)."""
    return tomllib.loads((ROOT / RUNS[name][0]).read_text())


def check(run: Path, name: str, tol: float, drift_bound: float, strong) -> dict:
    sc, s = shipped_scene(name), series_of(run)
    period = float(sc["ambient"]["period"])
    assert s["t"][-1] == pytest.approx(period), "the run did not reach the end of the period"
    sel = s["t"] <= period + 1e-9
    t = s["t"][sel]
    R, P = theory(sc, t)
    strong(R / float(sc["reference"]["R0"]))            # the reference really is strong
    e = {"e_R": rel_error(s["R"][sel], R), "e_P": rel_error(s["P_B"][sel], P)}
    drift = float(np.max(np.abs(s["liquid_volume_drift"])))
    print(f"{name}: e_R {e['e_R']:.4f} e_P {e['e_P']:.4f} (tolerance {tol}), "
          f"max |drift| {drift:.2e} (bound {drift_bound:g}), max mixing {np.max(s['mixing']):g}, "
          f"R/R0 {R.min() / R[0]:.3f}..{R.max() / R[0]:.3f}")
    # the ambient the run applied is the shipped scene's
    assert np.allclose(s["P_inf"], ambient(sc)(s["t"]), rtol=1e-12, atol=1e-12), "P_inf"
    assert e["e_R"] <= tol and e["e_P"] <= tol, e
    assert np.all(s["mixing"] == 0.0), "mixing"
    assert np.isfinite(drift) and drift < drift_bound, drift
    # the code's own report (its reference from the run's scene.toml) says the same
    rep = json.loads((run / "summary.json").read_text())["errors"]
    assert rep["window"] == [0.0, period]
    for k in ("e_R", "e_P"):
        assert abs(rep[f"{k}_2"] - e[k]) < 1e-3, (k, rep, e)
    return e


# ------------------------------------------------------------------------------- tests
def test_planar_half_p0_follows_planar_rp_over_the_first_period(run_planar):
    def strong(r):      # half of p0: RP compresses the gas to 0.59 R0 in the first period
        assert r.min() < 0.65 and r.max() > 1.3, (r.min(), r.max())
    check(run_planar, "planar_strong_10", TOL_PLANAR, TOL_DRIFT["planar"], strong)


def test_circular_20_percent_follows_circular_rp_over_the_first_period(run_circular):
    def strong(r):      # RP's R swings by 20% of R0 in the first period
        assert abs(r.max() - 1.0) > 0.19 or abs(1.0 - r.min()) > 0.19, (r.min(), r.max())
    check(run_circular, "circular_strong_10", TOL_CIRCULAR, TOL_DRIFT["circular"], strong)
