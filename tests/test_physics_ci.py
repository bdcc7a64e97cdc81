"""Physics in CI: coarse runs of the shipped scenes against THEORY, on 1 rank.

Each check compares a run with an equation, never with a number copied from an earlier run:

- planar bubble at 10:1 and 1000:1 (dx 0.1, t in [0, 70]): ``e_R``, ``e_P`` against planar
  Rayleigh-Plesset (eq. 16) at most 0.03;
- ring-down at 10:1 (dx 0.1, 1.3 periods): the measured frequency within 1% of the
  gas-inertia frequency (``x tan x = mu``) and within 2% of eq. 21;
- circular bubble at 10:1 (dx 0.1, the first period t in [0, 30]): ``e_R``, ``e_P`` against
  circular RP (eq. 15 with surface tension) at most 0.05;
- the liquid volume drift (series column) stays small, and the ambient pressure the run
  applied is the scene's ``p0 + amplitude sin(2 pi t / period)``.

The theory is integrated HERE (scipy DOP853, rtol 1e-11) from the numbers in the run's
``scene.toml``, so a fault in the code's own reference (``cisph_par.rp``) or in its ambient
pressure cannot cancel out between run and reference. The code's ``summary.json`` errors must
agree with the test's own: that checks the reported numbers as well.

The runs go through the CLI (``python -m cisph_par run``, one rank each) as subprocesses,
started together when the module's first test asks for one, so on 2 cores they overlap (the
single-rate 1000:1 run over half a period is ~55 s on one rank, the gas's sound speed setting
its step; the planar scenes as shipped sub-step the gas, ~12 s for the whole period).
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

# name -> (scene file, overrides). Everything else as shipped.
RUNS = {
    "planar_1000": ("config/planar_rp_1000.toml", ()),
    # the first half period (the compression) of the two newer planar scenes, to keep make
    # test short: 76 and 113 s on one rank of two busy ones
    "planar_gravity_1000": ("config/planar_rp_gravity_1000.toml",
                            ("time.t_end=35", "reference.window=[0.0, 35.0]")),
    "planar_walls_1000": ("config/planar_rp_walls_1000.toml",
                          ("time.t_end=35", "reference.window=[0.0, 35.0]")),
    "planar_10": ("config/planar_rp_10.toml", ()),
    # dx 0.1, not the scene's 0.05: the first period at 10:1 (13 s on one rank)
    "circular_10": ("config/circular_rp_10.toml", ("scene.dx=0.1", "time.t_end=30")),
    # the ring-down: its period is 134 time units (eq. 21 about R_eq = 2.525, 132; gas inertia at
    # 10:1, 1.2% longer), and two upward crossings of the mean need t > 1.25 periods. At 10:1
    # that is 2500 steps (~35 s on one rank); at 1000:1 the gas's sound speed makes it 25000
    # (~4.5 min), over the budget of `make test`
    "ringdown_10": ("config/planar_ringdown_10.toml",
                    ("time.t_end=180", "reference.window=[0.0, 180.0]")),
    # the planar scenes sub-step the gas within the liquid's step (time.substeps = 64, as
    # shipped); single-rate, the planar bubble's compression (half its period), about 55 s on
    # one rank; multi-rate, the circular bubble's first period, about 20 s (single-rate 65 s)
    "planar_1000_single_rate": ("config/planar_rp_1000.toml",
                                ("time.substeps=1", "time.t_end=35",
                                 "reference.window=[0.0, 35.0]")),
    "circular_1000_multirate": ("config/circular_rp_1000.toml",
                                ("scene.dx=0.1", "time.t_end=30", "time.substeps=64")),
}
TIMEOUT = 900           # per run, seconds: a hung run fails the test instead of CI

TOL_PLANAR = 0.03       # e_R_2, e_P_2 against planar RP; measured 0.013 (1000:1), 0.022 (10:1)
TOL_CIRCULAR = 0.05     # against circular RP at dx 0.1; measured 0.038 / 0.042
TOL_FREQ_GAS = 0.01     # ring-down frequency against the gas-inertia root; measured -0.11%
TOL_FREQ_21 = 0.02      # against eq. 21 (massless gas; 1.2% above the gas-inertia root at 10:1)


def sampling_bound(perimeter: float, area: float, dx: float = 0.1, h: float = 0.13) -> float:
    """The liquid area's own resolution (diagnostics.liquid_area): a sample of spacing
    ``s = dx/4`` next to the outline errs by up to ``s^2 / (8 h)`` per unit length of it, and a
    moving outline can swing by twice that; relative to the area."""
    s = dx / 4
    return 2.0 * perimeter * s * s / (8.0 * h) / area


# |liquid_volume_drift| (the liquid's area inside its outline) over the run: the sampling bound
# (planar: two surfaces of width 1 on a slab of 3.5, 6.9e-4; circular: an annulus 0.5-1.5,
# 2.4e-3), rounded up
TOL_DRIFT = {"planar": 1e-3, "circular": 3e-3}
assert TOL_DRIFT["planar"] > sampling_bound(2.0, 3.5)
assert TOL_DRIFT["circular"] > sampling_bound(2 * np.pi * 2.0, np.pi * (1.5 ** 2 - 0.5 ** 2))


# ------------------------------------------------------------------------------- the runs
class _Runs:
    """Starts the runs it is asked for, all at once; ``get(name)`` waits for one."""

    def __init__(self, base: Path, names, runs: dict | None = None, timeout: float = TIMEOUT):
        self.base, self.procs, self.t0 = base, {}, {}
        self.runs, self.timeout = runs if runs is not None else RUNS, timeout
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1",
                   OMP_NUM_THREADS="1")
        for name in names:
            scene, sets = self.runs[name]
            out = base / name
            cmd = [sys.executable, "-m", "cisph_par", "run", scene, "--out", str(out), "--quiet"]
            for s in sets:
                cmd += ["--set", s]
            log = open(base / f"{name}.log", "w")
            self.t0[name] = time.monotonic()
            self.procs[name] = (subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log,
                                                 stderr=subprocess.STDOUT), log)

    def get(self, name: str) -> Path:
        proc, log = self.procs[name]
        try:
            rc = proc.wait(timeout=max(1.0, self.timeout - (time.monotonic() - self.t0[name])))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            pytest.fail(f"{name}: no result within {self.timeout} s")
        log.close()
        text = (self.base / f"{name}.log").read_text()
        assert rc == 0, f"{name} exited {rc}:\n{text[-3000:]}"
        return self.base / name

    def close(self):
        for proc, log in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory):
    """The runs the selected tests of this module need (by their ``run_*`` fixtures)."""
    wanted = set()
    for item in request.session.items:
        if item.module is request.module:
            wanted |= {f[4:] for f in getattr(item, "fixturenames", ()) if f[4:] in RUNS}
    r = _Runs(tmp_path_factory.mktemp("physics_ci"), sorted(wanted))
    yield r
    r.close()


def _run_fixture(name: str):
    """``run_<name>``: the directory of the run ``name`` of :data:`RUNS` (made on demand)."""
    @pytest.fixture(scope="module", name=f"run_{name}")
    def run(runs):
        return runs.get(name)
    return run


for _name in RUNS:
    globals()[f"run_{_name}"] = _run_fixture(_name)


# ------------------------------------------------------------------------------- theory
def scene_of(run: Path) -> dict:
    return tomllib.loads((run / "scene.toml").read_text())


def series_of(run: Path) -> np.ndarray:
    return np.genfromtxt(run / "series.csv", delimiter=",", names=True)


def ambient(sc: dict):
    """``P_inf(t) = p0 + amplitude sin(2 pi t / period)`` from the scene's [ambient] block."""
    a = sc["ambient"]
    p0, amp, period = float(a["p0"]), float(a.get("amplitude", 0.0)), a.get("period")
    if amp == 0.0:
        return lambda t: p0 + 0.0 * np.asarray(t, float)
    return lambda t: p0 + amp * np.sin(2.0 * np.pi * np.asarray(t, float) / float(period))


def theory(sc: dict, t: np.ndarray):
    """Rayleigh-Plesset, written out here: ``(R(t), P_B(t))`` at the times ``t``.

    planar (eq. 16):   ``R'' = (P_B - P_inf) / (rho_L H)``, ``H = R_inf0 - R0``, ``P_B = P_B0 R0/R``;
                       under gravity ``g`` (down the last axis) ``R'' = (P_top - P_inf) / (rho_L H)
                       - g``, the gas column isothermal and hydrostatic with a fixed mass
                       ``M = P_B0 (exp(g R0/c^2) - 1) / g`` per width, ``P_top = M g /
                       (exp(g R / c^2) - 1)`` at the interface, ``P_B = M c^2 / R`` its mean
    circular (eq. 15): ``R R'' ln(Ri/R) + R'^2 ln(Ri/R) + (R^2/Ri^2 - 1) R'^2 / 2
                       = (P_B - P_inf - S/R) / rho_L - 2 nu R' (1/R - R/Ri^2)``,
                       ``Ri^2 = Ri0^2 - R0^2 + R^2`` (liquid area), ``P_B = P_B0 (R0/R)^2``
    (the viscous term is the normal stress of the radial potential flow on both surfaces).
    """
    from scipy.integrate import solve_ivp
    ref, liq, gas = sc["reference"], sc["phase"]["liquid"], sc["phase"]["gas"]
    R0, Ri0, rho = float(ref["R0"]), float(ref["R_inf"]), float(liq["rho"])
    P_B0 = float(ref.get("P_B0", float(gas["rho"]) * float(gas["c"]) ** 2))
    p_inf = ambient(sc)
    grav = -float(sc.get("physics", {}).get("gravity", [0.0])[-1])
    p_b = None                                  # P_B(R) when it is not P_B0 (R0/R)^d
    if ref["model"] == "rp_planar" and grav > 0:
        H, c2, d = Ri0 - R0, float(gas["c"]) ** 2, 1
        M = P_B0 * math.expm1(grav * R0 / c2) / grav

        def rhs(tt, y):
            top = M * grav / math.expm1(grav * y[0] / c2)
            return (y[1], (top - p_inf(tt)) / (rho * H) - grav)

        def p_b(R):
            return M * c2 / R
    elif ref["model"] == "rp_planar":
        H, d = Ri0 - R0, 1

        def rhs(tt, y):
            return (y[1], (P_B0 * R0 / y[0] - p_inf(tt)) / (rho * H))
    elif ref["model"] == "rp_circular":
        S = float(sc.get("surface_tension", {}).get("sigma", 0.0))
        nu, c2, d = float(liq.get("nu", 0.0)), Ri0 ** 2 - R0 ** 2, 2

        def rhs(tt, y):
            R, V = y
            ri2 = c2 + R * R
            lg = 0.5 * math.log(ri2 / (R * R))
            num = ((P_B0 * (R0 / R) ** 2 - p_inf(tt) - S / R) / rho
                   - 2.0 * nu * V * (1.0 / R - R / ri2) - (R * R / ri2 - 1.0) * 0.5 * V * V
                   - V * V * lg)
            return (V, num / (R * lg))
    else:
        raise AssertionError(f"no theory here for {ref['model']}")
    sol = solve_ivp(rhs, (0.0, float(t[-1])), [R0, 0.0], method="DOP853", rtol=1e-11,
                    atol=[1e-13 * R0, 1e-13 * R0], dense_output=True)
    assert sol.success, sol.message
    R = sol.sol(t)[0]
    return R, (P_B0 * (R0 / R) ** d if p_b is None else p_b(R))


def rel_error(x, x_ref) -> float:
    """``||x - x_ref||_2 / ||x_ref - x_ref(0)||_2`` (the README's e_2: relative to the excursion)."""
    return float(np.linalg.norm(x - x_ref) / np.linalg.norm(x_ref - x_ref[0]))


def errors_against_theory(run: Path) -> dict:
    sc, s = scene_of(run), series_of(run)
    t0, t1 = sc["reference"].get("window", (0.0, s["t"][-1]))
    sel = (s["t"] >= t0 - 1e-9) & (s["t"] <= t1 + 1e-9)
    t = s["t"][sel]
    R, P = theory(sc, t)
    return {"e_R": rel_error(s["R"][sel], R), "e_P": rel_error(s["P_B"][sel], P), "n": len(t),
            "t_last": float(t[-1])}


def check_against_theory(run: Path, tol: float, t_end: float) -> dict:
    e = errors_against_theory(run)
    print(f"{run.name}: e_R {e['e_R']:.4f} e_P {e['e_P']:.4f} (tolerance {tol})")
    assert e["t_last"] == pytest.approx(t_end), "the run did not reach its end"
    assert e["e_R"] <= tol and e["e_P"] <= tol, e
    # the code's own error report (summary.json, its reference cisph_par.rp) says the same
    rep = json.loads((run / "summary.json").read_text())["errors"]
    for k in ("e_R", "e_P"):
        assert rep[f"{k}_2"] is not None and abs(rep[f"{k}_2"] - e[k]) < 1e-3, (k, rep, e)
    return e


def check_ambient(run: Path) -> None:
    """The P_inf column is the scene's forcing at the row's time."""
    s = series_of(run)
    assert np.allclose(s["P_inf"], ambient(scene_of(run))(s["t"]), rtol=1e-12, atol=1e-12)


def check_drift(run: Path, bound: float) -> None:
    drift = np.max(np.abs(series_of(run)["liquid_volume_drift"]))
    print(f"{run.name}: max |liquid_volume_drift| {drift:.3g} (bound {bound:g})")
    assert np.isfinite(drift) and drift < bound


# ------------------------------------------------------------------------------- tests
def test_planar_1000_follows_planar_rp(run_planar_1000):
    """The paper's planar bubble as shipped, the gas sub-stepped within the liquid's step:
    against planar RP over the whole forcing period, with a fifth of the gas's steps as PPE
    solves or fewer."""
    check_multirate(run_planar_1000)
    check_against_theory(run_planar_1000, TOL_PLANAR, 70.0)
    check_ambient(run_planar_1000)
    check_drift(run_planar_1000, TOL_DRIFT["planar"])


def check_multirate(run: Path) -> None:
    """The run took sub-steps: at least five gas steps per PPE solve."""
    s = json.loads((run / "summary.json").read_text())
    print(f"{run.name}: {s['steps']} PPE solves, {s['gas_substeps']} gas sub-steps")
    assert s["gas_substeps"] >= 4 * s["steps"] > 0


def test_planar_1000_single_rate_follows_planar_rp(run_planar_1000_single_rate):
    """Single-rate stepping (a PPE solve at every acoustic step) on the paper's planar bubble
    over its compression: the same theory and band."""
    s = json.loads((run_planar_1000_single_rate / "summary.json").read_text())
    assert s["gas_substeps"] == 0 and s["steps"] > 0
    check_against_theory(run_planar_1000_single_rate, TOL_PLANAR, 35.0)
    check_drift(run_planar_1000_single_rate, TOL_DRIFT["planar"])


def test_circular_1000_with_gas_substeps_follows_circular_rp(run_circular_1000_multirate):
    """Multi-rate stepping on the circular bubble at 1000:1 (dx 0.1, the first period), with
    surface tension: the liquid's pressure next to the gas follows the gas through the
    sub-steps, without which the ring packing's mode grows from the first maximum radius."""
    check_multirate(run_circular_1000_multirate)
    check_against_theory(run_circular_1000_multirate, TOL_CIRCULAR, 30.0)
    check_drift(run_circular_1000_multirate, TOL_DRIFT["circular"])


def test_planar_under_gravity_follows_planar_rp_with_its_weight(run_planar_gravity_1000):
    """The planar bubble under gravity (the slab's weight 10% of P_inf, the gas stratified):
    against planar RP with the slab's weight and the gas column's hydrostatic profile, over
    the first half period."""
    check_against_theory(run_planar_gravity_1000, TOL_PLANAR, 35.0)
    check_drift(run_planar_gravity_1000, TOL_DRIFT["planar"])


def test_planar_between_walls_follows_planar_rp(run_planar_walls_1000):
    """The planar bubble between two free-slip side walls (the liquid and the gas sliding
    along them): the same RP as the periodic one, within the same tolerance, over the first
    half period."""
    check_against_theory(run_planar_walls_1000, TOL_PLANAR, 35.0)
    check_drift(run_planar_walls_1000, TOL_DRIFT["planar"])


def test_planar_10_follows_planar_rp(run_planar_10):
    check_against_theory(run_planar_10, TOL_PLANAR, 70.0)
    check_ambient(run_planar_10)
    check_drift(run_planar_10, TOL_DRIFT["planar"])


def test_circular_10_follows_circular_rp_over_the_first_period(run_circular_10):
    check_against_theory(run_circular_10, TOL_CIRCULAR, 30.0)
    check_ambient(run_circular_10)
    check_drift(run_circular_10, TOL_DRIFT["circular"])


def upward_crossing_frequency(t, x):
    """Frequency from the first and last upward crossings of ``x`` (linear interpolation)."""
    s = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    tc = t[s] - x[s] * (t[s + 1] - t[s]) / (x[s + 1] - x[s])
    return (len(tc) - 1) / (tc[-1] - tc[0]) if len(tc) >= 2 else float("nan"), len(tc) - 1


def gas_inertia_frequency(R, H, rho_L, rho_g, c):
    """The planar bubble with the gas's mass (docs/method.md, "The references, and the paper's slips"): a standing acoustic wave in the gas
    column, ``x tan x = mu``, ``x = omega R / c``, ``mu = rho_g R / (rho_L H)``; as ``mu -> 0``
    it is eq. 21. Returns ``omega / (2 pi)``."""
    from scipy.optimize import brentq
    mu = rho_g * R / (rho_L * H)
    x = brentq(lambda x: x * math.sin(x) - mu * math.cos(x), 0.0, 0.5 * math.pi, xtol=1e-15)
    return x * c / R / (2.0 * math.pi)


def test_ringdown_10_rings_at_the_natural_frequency(run_ringdown_10):
    """A free oscillation about ``R_eq = R0 P_B0 / P_inf``: eq. 21 linearised about it,
    ``omega^2 = P_inf / (rho_L H R_eq)``, and, since the run carries the gas's mass (10:1:
    ``mu = 0.07``), the gas-inertia root, which it must follow more closely."""
    from cisph_par import rp
    run = run_ringdown_10
    sc, s = scene_of(run), series_of(run)
    assert s["t"][-1] == pytest.approx(180.0)
    ref, gas = sc["reference"], sc["phase"]["gas"]
    R0, H = float(ref["R0"]), float(ref["R_inf"]) - float(ref["R0"])
    rho_L = float(sc["phase"]["liquid"]["rho"])
    rho_g, c, p_inf = float(gas["rho"]), float(gas["c"]), float(sc["ambient"]["p0"])
    R_eq = R0 * rho_g * c * c / p_inf
    f21 = math.sqrt(p_inf / (rho_L * H * R_eq)) / (2.0 * math.pi)
    f_gas = gas_inertia_frequency(R_eq, H, rho_L, p_inf / c ** 2, c)
    # the code's own formula (cisph_par.rp) is the same root
    assert rp.planar_gas_inertia_frequency(R_eq, H, rho_L, p_inf / c ** 2, c) == \
        pytest.approx(f_gas, rel=1e-9)
    f_run, periods = upward_crossing_frequency(s["t"], s["R"] - np.mean(s["R"]))
    # the theory's own oscillation, measured the same way over the same span (amplitude effects)
    R_th, _ = theory(sc, s["t"])
    f_th, _ = upward_crossing_frequency(s["t"], R_th - np.mean(R_th))
    print(f"ringdown 10:1: f_run {f_run:.6f} ({periods} period(s)), gas inertia {f_gas:.6f} "
          f"({f_run / f_gas - 1:+.4f}), eq. 21 {f21:.6f} ({f_run / f21 - 1:+.4f}), "
          f"RP measured alike {f_th:.6f}")
    assert periods >= 1
    assert abs(f_th / f21 - 1) < 1e-3                   # the measurement itself is sound
    assert abs(f_run / f_gas - 1) < TOL_FREQ_GAS
    assert abs(f_run / f21 - 1) < TOL_FREQ_21
    # and it rings about R_eq with the theory's amplitude (no blow-up, no death)
    amp_run, amp_th = np.ptp(s["R"]), np.ptp(R_th)
    assert 0.7 < amp_run / amp_th < 1.3, (amp_run, amp_th)
    assert abs(np.mean(s["R"]) / np.mean(R_th) - 1) < 0.01
