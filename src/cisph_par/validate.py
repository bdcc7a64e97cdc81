"""``rp`` and ``validate`` commands: a scene's RP reference alone, and a run against it.

``cmd_rp(cfg, out_dir)`` writes ``rp.csv`` (``t,R,P_B,P_inf,dRdt``) and ``rp.png``.
``cmd_validate(run_dir)`` reads ``series.csv`` and the scene copy ``scene.toml`` of a finished run,
prints the error table and writes ``validation.json``, ``fig2.png`` and ``fig3.png`` there.
``compare(series, problem, window)`` is the pure part the run command puts in ``summary.json``.
Every file is written to a temporary name and renamed, so nothing is left half-written.
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np

from . import analysis, rp
from .errors import MISSED_REFERENCE, InputError, OutputFailure

CSV_COLUMNS = ("t", "R", "P_B", "P_inf", "dRdt")


def _atomic(path: Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it onto ``path``."""
    fd, tmp = tempfile.mkstemp(dir=str(path.parent), prefix=".tmp-", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_csv(path: Path, columns: Mapping[str, np.ndarray]) -> None:
    """Comma-separated columns with a one-line header (no ``#``), full double precision."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    _atomic(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(names),
                                         comments="", fmt="%.17g"))


def read_series(path: Path, required: tuple = ("t", "R", "P_B")) -> dict[str, np.ndarray]:
    """A run's ``series.csv`` as a dict of float arrays; InputError names a missing file or column."""
    if not path.is_file():
        raise InputError(f"{path}: series file does not exist")
    try:
        arr = np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True, dtype=float))
    except ValueError as exc:
        raise InputError(f"{path}: not a readable CSV series ({exc})") from None
    names = arr.dtype.names or ()
    for col in required:
        if col not in names:
            raise InputError(f"{path}: missing column '{col}' (has {', '.join(names) or 'none'})")
    if arr.size < 2:
        raise InputError(f"{path}: needs at least two rows, has {arr.size}")
    return {k: np.asarray(arr[k], dtype=float) for k in names}


def _jsonable(obj: Any) -> Any:
    """Replace non-finite floats by None (JSON has no NaN/inf) and numpy scalars by Python ones."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _frequencies(problem: rp.RPProblem, gas: Optional[tuple[float, float]]) -> dict[str, Optional[float]]:
    """Forcing ``f_F``, natural ``f_N`` and, for the planar model with a known gas, ``f_N_gas``
    (gas inertia, ``x tan x = mu``)."""
    out: dict[str, Optional[float]] = {"f_F": problem.p_inf.frequency, "f_N": None, "f_N_gas": None}
    try:
        out["f_N"] = rp.natural_frequency(problem)
    except ValueError:
        pass  # over-damped or unstable linearisation: no natural frequency to mark
    if problem.model == "rp_planar" and gas is not None:
        out["f_N_gas"] = rp.planar_gas_inertia_frequency(problem.R0, problem.R_inf0 - problem.R0,
                                                         problem.rho_L, gas[0], gas[1])
    return out


def _compare(series: Mapping[str, np.ndarray], problem: rp.RPProblem,
             window: Optional[tuple[float, float]], gas: Optional[tuple[float, float]]
             ) -> tuple[dict[str, Any], rp.RPSolution]:
    """The comparison and the reference it used (computed by RK4 to the run's last time)."""
    t = np.asarray(series["t"], dtype=float)
    t_last = float(np.nanmax(t))
    if not t_last > 0.0:
        raise InputError("series: the run has no time after t = 0")
    ref = rp.solve(problem, t_last)
    w = (0.0, t_last) if window is None else (float(window[0]), float(window[1]))
    eR = analysis.errors(t, series["R"], ref.t, ref.R, w)
    eP = analysis.errors(t, series["P_B"], ref.t, ref.P_B, w)
    out: dict[str, Any] = {"model": problem.model, "window": [w[0], w[1]],
                           "covered": [eR["t0"], eR["t1"]], "n": eR["n"],
                           "e_R_2": eR["e_2"], "e_R_max": eR["e_max"],
                           "e_P_2": eP["e_2"], "e_P_max": eP["e_max"]}
    if problem.p_inf.is_step:       # a collapse is judged by how deep and how soon it turns
        out["first_minimum"] = analysis.first_minimum_errors(t, series["R"], ref.t, ref.R)
    out.update(_frequencies(problem, gas))
    return out, ref


def compare(series: Mapping[str, np.ndarray], problem: rp.RPProblem,
            window: Optional[tuple[float, float]] = None,
            gas: Optional[tuple[float, float]] = None) -> dict[str, Any]:
    """Errors of a run series (``t``, ``R``, ``P_B`` arrays) against the RP reference.

    ``e_R_2, e_R_max, e_P_2, e_P_max`` as in :func:`analysis.errors` (relative to the reference's
    excursion from its initial value) on ``window`` (default: the whole run), plus ``f_F``, ``f_N``
    and, given ``gas = (rho_g, c)`` for a planar problem, ``f_N_gas``.
    """
    return _compare(series, problem, window, gas)[0]


def _gas_of(cfg: Any) -> Optional[tuple[float, float]]:
    """``(rho_g, c)`` of the scene's isothermal gas phase, if any."""
    gas = rp._liquid_and_gas(cfg.phases)[1]
    if gas is None or getattr(gas, "c", None) is None:
        return None
    return float(gas.rho), float(gas.c)


def _problem(cfg: Any) -> rp.RPProblem:
    problem = rp.problem_from_config(cfg)
    if problem is None:
        raise InputError(f"reference.model: scene '{cfg.scene.name}' has no reference (model = 'none')")
    return problem


def cmd_rp(cfg: Any, out_dir: str | os.PathLike) -> int:
    """Write the scene's RP reference over ``[0, time.t_end]``: ``rp.csv`` and ``rp.png``."""
    problem = _problem(cfg)
    sol = rp.solve(problem, float(cfg.time.t_end))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "rp.csv", sol.columns())
    analysis.plot_fig2(str(out / "rp.png"), sol.t, sol.R, sol.P_B, P_inf=(sol.t, sol.P_inf),
                       title=f"{cfg.scene.name}: {problem.model} reference")
    fr = _frequencies(problem, _gas_of(cfg))
    extra = "".join(f", {k} = {v:.6g}" for k, v in fr.items() if v is not None)
    print(f"rp {cfg.scene.name} ({problem.model}): t in [0, {sol.t[-1]:g}], {sol.t.size} samples, "
          f"R in [{sol.R.min():.6g}, {sol.R.max():.6g}], P_B in [{sol.P_B.min():.6g}, "
          f"{sol.P_B.max():.6g}]{extra}")
    print(f"wrote {out / 'rp.csv'}, {out / 'rp.png'}")
    return 0


def _scene_path(run_dir: Path) -> Path:
    """``run_dir/scene.toml``, else the ``scene_file`` named by ``summary.json``."""
    copy = run_dir / "scene.toml"
    if copy.is_file():
        return copy
    summary = run_dir / "summary.json"
    if summary.is_file():
        try:
            scene = json.loads(summary.read_text()).get("scene_file")
        except (ValueError, AttributeError):
            scene = None
        if scene:
            p = Path(scene)
            # A relative scene_file was named from the run's working directory, or the run's own.
            return p if p.is_absolute() or p.is_file() or not (run_dir / p).is_file() else run_dir / p
    raise InputError(f"{run_dir}: no scene.toml and no scene_file in summary.json")


def _spectra(series: Mapping[str, np.ndarray], ref: rp.RPSolution) -> Optional[dict]:
    """DFT of ``P_B`` over the run's span up to its first non-finite value (the longest span gives
    the finest bins, as in the paper's Fig. 3), for the run and for the reference on the same
    times (same bins). None if there are too few samples."""
    t = np.asarray(series["t"], dtype=float)
    p = np.asarray(series["P_B"], dtype=float)
    bad = np.nonzero(~(np.isfinite(t) & np.isfinite(p)))[0]
    end = bad[0] if bad.size else t.size
    if end < 4:
        return None
    ts, ps = t[:end], p[:end]
    return {"run": analysis.dft(ts, ps), "ref": analysis.dft(ts, np.interp(ts, ref.t, ref.P_B))}


def _print_table(name: str, res: Mapping[str, Any]) -> None:
    print(f"validate {name} ({res['model']}) on [{res['covered'][0]:g}, {res['covered'][1]:g}], "
          f"{res['n']} samples")
    print(f"  {'':4s} {'e_2':>11s} {'e_max':>11s}")
    for lab, key in (("R", "e_R"), ("P_B", "e_P")):
        print(f"  {lab:4s} {res[key + '_2']:11.4e} {res[key + '_max']:11.4e}")
    freqs = ", ".join(f"{k} = {res[k]:.5g}" for k in ("f_F", "f_N", "f_N_gas") if res.get(k))
    if freqs:
        print(f"  {freqs}")
    for k in ("peaks_run", "peaks_ref"):
        print(f"  DFT {k[6:]} peaks: " + ", ".join(f"{f:.4g} ({a:.3g})" for f, a in res[k]))


def tolerance_verdict(errors: Mapping[str, Any], reference: Any, t_last: float) -> Optional[str]:
    """A one-line message when ``e_R`` or ``e_P`` (the relative L2 errors over the reference
    window, ``e_R_2`` / ``e_P_2``) exceeds the scene's ``reference.tolerance``; None when they
    do not, when the scene declares no tolerance, or when the run (last time ``t_last``) ended
    before the window did: the tolerance is declared for the whole window, and errors relative
    to the excursion of a part of it are not comparable with it."""
    tol = getattr(reference, "tolerance", None)
    window = getattr(reference, "window", None)
    if tol is None or not errors or (window and t_last < window[1] * (1 - 1e-9)):
        return None
    bad = [f"{k[:3]} = {errors[k]:.4g}" for k in ("e_R_2", "e_P_2")
           if not (errors.get(k) is not None and errors[k] <= tol)]
    if not bad:
        return None
    return (f"{' and '.join(bad)} against {reference.model} exceed reference.tolerance = "
            f"{tol:g}")


def cmd_validate(run_dir: str | os.PathLike) -> int:
    """Compare a finished run with its RP reference: table on stdout, ``validation.json``,
    ``fig2.png`` (radius and pressure) and ``fig3.png`` (DFT of ``P_B``) in ``run_dir``."""
    from . import config

    d = Path(run_dir)
    if not d.is_dir():
        raise InputError(f"{run_dir}: run directory does not exist")
    series = read_series(d / "series.csv")
    cfg = config.load(_scene_path(d))
    problem = _problem(cfg)
    res, ref = _compare(series, problem, cfg.reference.window, _gas_of(cfg))
    spec = _spectra(series, ref)
    res["peaks_run"] = analysis.dft_peaks(*spec["run"], n=3) if spec else []
    res["peaks_ref"] = analysis.dft_peaks(*spec["ref"], n=3) if spec else []
    _print_table(cfg.scene.name, res)
    try:
        written = _write_validation(d, cfg, problem, res, ref, series, spec)
    except OSError as exc:     # a read-only or full disk: the table above is the result
        raise OutputFailure(f"{d}: cannot write the validation files: "
                            f"{exc.strerror or exc}") from None
    print("wrote " + ", ".join(str(p) for p in written))
    verdict = tolerance_verdict(res, cfg.reference, float(series["t"][-1]))
    if verdict:
        print(f"cisph_par: {verdict}", file=sys.stderr, flush=True)
        return MISSED_REFERENCE
    return 0


def _write_validation(d: Path, cfg: Any, problem: Any, res: dict, ref: Any, series: Any,
                      spec: Optional[dict]) -> list:
    """``validation.json``, ``fig2.png`` and (with spectra) ``fig3.png`` in ``d``."""
    text = json.dumps(_jsonable(res), indent=2) + "\n"
    _atomic(d / "validation.json", lambda tmp: Path(tmp).write_text(text))
    analysis.plot_fig2(str(d / "fig2.png"), ref.t, ref.R, ref.P_B, series["t"], series["R"],
                       series["P_B"], title=f"{cfg.scene.name}: run against {problem.model}")
    written = [d / "validation.json", d / "fig2.png"]
    if spec:
        extra = [(r"$f_N$ (gas inertia)", res["f_N_gas"])] if res.get("f_N_gas") else []
        analysis.plot_fig3(str(d / "fig3.png"), [("RP", *spec["ref"]), ("SPH", *spec["run"])],
                           f_forcing=res["f_F"], f_natural=res["f_N"], extra=extra,
                           title=f"{cfg.scene.name}: DFT of $P_B$")
        written.append(d / "fig3.png")
    return written
