"""Error measures, DFT, figures and the validate command on series built from the reference."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cisph_par import analysis, rp, validate
from cisph_par.errors import InputError


def _planar() -> rp.RPProblem:
    return rp.RPProblem("rp_planar", 2.5, 6.0, 20.0, 1000.0, rp.AmbientPressure(20.0, 1.5, 70.0))


def test_errors_zero_on_itself() -> None:
    ref = rp.solve(_planar(), 70.0)
    for X in (ref.R, ref.P_B):
        e = analysis.errors(ref.t, X, ref.t, X, (0.0, 70.0))
        assert e["e_2"] == 0.0 and e["e_max"] == 0.0 and e["n"] == ref.t.size


def test_errors_known_perturbations() -> None:
    ref = rp.solve(_planar(), 70.0)
    exc = ref.R - ref.R[0]
    # A relative scaling of the excursion by eps is an error of exactly eps in both norms.
    e = analysis.errors(ref.t, ref.R + 0.03 * exc, ref.t, ref.R, (0.0, 70.0))
    assert e["e_2"] == pytest.approx(0.03, rel=1e-12) and e["e_max"] == pytest.approx(0.03, rel=1e-12)
    # A constant offset delta: e_2 = delta sqrt(n) / ||exc||_2, e_max = delta / max|exc|.
    d = 1e-3
    e = analysis.errors(ref.t, ref.R + d, ref.t, ref.R, (0.0, 70.0))
    assert e["e_2"] == pytest.approx(d * math.sqrt(exc.size) / np.linalg.norm(exc), rel=1e-12)
    assert e["e_max"] == pytest.approx(d / np.max(np.abs(exc)), rel=1e-12)
    # Only the window counts: a perturbation after t = 35 is invisible on [0, 35].
    bumped = ref.P_B + np.where(ref.t > 35.0, 1.0, 0.0)
    e = analysis.errors(ref.t, bumped, ref.t, ref.P_B, (0.0, 35.0))
    assert e["e_2"] == 0.0 and e["t1"] <= 35.0
    # A run that failed (NaN) inside the window has infinite error.
    bad = ref.R.copy()
    bad[100] = np.nan
    assert analysis.errors(ref.t, bad, ref.t, ref.R, (0.0, 70.0))["e_2"] == math.inf
    with pytest.raises(ValueError):
        analysis.errors(ref.t, ref.R, ref.t, ref.R, (80.0, 90.0))


def test_errors_interpolate_reference_at_run_times() -> None:
    # Run sampled at its own (irregular) times; the reference on a fine grid is interpolated there.
    t_ref = np.linspace(0.0, 20.0, 2001)
    x_ref = 1.0 + np.sin(t_ref)
    rng = np.random.default_rng(1)
    t_run = np.sort(rng.uniform(0.0, 20.0, 157))
    x_run = 1.0 + 1.02 * np.sin(t_run)
    e = analysis.errors(t_run, x_run, t_ref, x_ref)
    assert e["e_2"] == pytest.approx(0.02, rel=1e-6) and e["e_max"] == pytest.approx(0.02, rel=1e-5)


def test_dft_two_tone_to_one_bin() -> None:
    # Non-integer bins on purpose (leakage), irregular sampling (resampling), and a mean to remove.
    rng = np.random.default_rng(7)
    t = np.sort(np.r_[0.0, rng.uniform(0.0, 600.0, 2400), 600.0])
    f1, f2 = 0.01371, 0.0523
    x = 20.0 + 1.0 * np.sin(2 * np.pi * f1 * t) + 0.3 * np.cos(2 * np.pi * f2 * t + 0.4)
    f, a = analysis.dft(t, x)
    df = f[1] - f[0]
    assert df == pytest.approx(1.0 / 600.0, rel=1e-3)
    peaks = analysis.dft_peaks(f, a, 2)
    print(f"bin {df:.5f}; peaks {peaks}; true {f1}, {f2}")
    assert abs(peaks[0][0] - f1) <= df and abs(peaks[1][0] - f2) <= df
    assert 0.6 < peaks[0][1] <= 1.0 and 0.18 < peaks[1][1] <= 0.3  # amplitudes, with leakage
    assert a[0] < 1e-3  # mean removed
    # On an exact bin the amplitude is exact.
    tu = np.arange(1000) * 0.5
    fu, au = analysis.dft(tu, 3.0 * np.sin(2 * np.pi * (25 / 500.0) * tu))
    (pf, pa), = analysis.dft_peaks(fu, au, 1)
    assert pf == pytest.approx(25 / 500.0, rel=1e-12) and pa == pytest.approx(3.0, rel=1e-9)


def test_plots_write_png(tmp_path: Path) -> None:
    ref = rp.solve(_planar(), 140.0)
    run_t = ref.t[::40]
    analysis.plot_fig2(str(tmp_path / "f2.png"), ref.t, ref.R, ref.P_B, run_t, ref.R[::40] * 1.01,
                       ref.P_B[::40], title="test")
    f, a = analysis.dft(ref.t, ref.P_B)
    analysis.plot_fig3(str(tmp_path / "f3.png"), [("RP", f, a), ("run", f, 1.1 * a)],
                       f_forcing=1 / 70.0, f_natural=rp.natural_frequency(_planar()),
                       extra=[("gas", 0.0075)])
    for name in ("f2.png", "f3.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert not list(tmp_path.glob(".tmp-*"))


SCENE = """
[scene]
name = "t_planar"
dim = 2
dx = 0.1
[domain]
lower = [0.0, 0.0]
upper = [1.0, 6.0]
periodic = [true, false]
[[region]]
phase = "gas"
shape = { type = "box", lower = [0.0, 0.0], upper = [1.0, 2.5] }
[[region]]
phase = "liquid"
shape = { type = "box", lower = [0.0, 2.5], upper = [1.0, 6.0] }
[phase.liquid]
model = "incompressible"
rho = 1000.0
[phase.gas]
model = "isothermal"
rho = 10.0
c = 1.4142135623730951
[ambient]
p0 = 20.0
amplitude = 1.5
period = 70.0
[time]
t_end = 140.0
output_interval = 0.5
[reference]
model = "rp_planar"
R0 = 2.5
R_inf = 6.0
window = [0.0, 70.0]
"""


def _run_dir(tmp_path: Path, eps_R: float, eps_P: float) -> tuple[Path, rp.RPProblem]:
    """A fake run: the reference at the output interval, its excursions scaled by known factors."""
    d = tmp_path / "run"
    d.mkdir()
    (d / "scene.toml").write_text(SCENE)
    problem = _planar()
    ref = rp.solve(problem, 140.0, 0.5, method="adaptive")
    series = {"t": ref.t, "R": ref.R + eps_R * (ref.R - ref.R[0]),
              "P_B": ref.P_B + eps_P * (ref.P_B - ref.P_B[0]), "P_inf": ref.P_inf, "ke": 0 * ref.t}
    validate.write_csv(d / "series.csv", series)
    return d, problem


def test_compare_and_cmd_validate(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    d, problem = _run_dir(tmp_path, 0.04, -0.02)
    series = validate.read_series(d / "series.csv")
    res = validate.compare(series, problem, (0.0, 70.0), gas=(10.0, math.sqrt(2.0)))
    # The reference inside compare is RK4 at its default step, the fake run DOP853: they agree to
    # ~1e-10, far below the known perturbation.
    assert res["e_R_2"] == pytest.approx(0.04, rel=1e-6) and res["e_R_max"] == pytest.approx(0.04, rel=1e-6)
    assert res["e_P_2"] == pytest.approx(0.02, rel=1e-6) and res["e_P_max"] == pytest.approx(0.02, rel=1e-6)
    assert res["n"] == 141 and res["covered"] == [0.0, 70.0]
    assert res["f_F"] == pytest.approx(1 / 70.0) and res["f_N_gas"] < res["f_N"]
    assert validate.cmd_validate(d) == 0
    out = capsys.readouterr().out
    print(out)
    assert "e_max" in out and "t_planar" in out
    saved = json.loads((d / "validation.json").read_text())
    assert saved["e_R_2"] == pytest.approx(0.04, rel=1e-6) and saved["e_P_max"] == pytest.approx(0.02, rel=1e-6)
    assert saved["peaks_run"][0][0] == pytest.approx(saved["peaks_ref"][0][0])
    for name in ("fig2.png", "fig3.png"):
        assert (d / name).stat().st_size > 1000


def test_cmd_validate_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        validate.cmd_validate(tmp_path / "absent")
    d = tmp_path / "r"
    d.mkdir()
    with pytest.raises(InputError, match="series"):
        validate.cmd_validate(d)
    validate.write_csv(d / "series.csv", {"t": np.arange(3.0), "R": np.ones(3)})
    with pytest.raises(InputError, match="P_B"):
        validate.cmd_validate(d)
    validate.write_csv(d / "series.csv", {"t": np.arange(3.0), "R": np.ones(3), "P_B": np.ones(3)})
    with pytest.raises(InputError, match="scene"):
        validate.cmd_validate(d)
