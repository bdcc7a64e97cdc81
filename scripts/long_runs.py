"""Per-forcing-period table of a bubble run against its Rayleigh-Plesset reference.

    python scripts/long_runs.py RUN_DIR [RUN_DIR ...] [--period T] [--no-fields]

For each run: one line on the run as a whole (scene, ratio, dx, ranks, particles, how far it
got, wall time, particle-steps per second per rank), then one row per forcing period
``[k T, (k+1) T]`` (``T`` the scene's ``ambient.period`` unless ``--period``) and a last row
over the whole run:

- ``e_R``, ``e_P``: the L2 errors over that period against the scene's RP reference (RK4,
  ``cisph_par.rp``, to the run's last output), relative to the reference's excursion from its
  value at ``t = 0`` over the same period (the measure ``summary.json`` uses);
- ``R`` run / RP: the radius's range over the period;
- the largest ``|liquid_volume_drift|`` and ``mixing`` of ``series.csv`` in the period;
- ``roughness``: the series column's value at the period's start and its largest value in
  the period; ``nan xN`` counts the outputs where the column is NaN (no gas particle within
  ``INTERFACE_GAP = 1.25 dx`` of a liquid one: under a strong expansion the gas's rows are
  stretched and the gas row facing the liquid moves beyond 1.25 dx of it although nothing
  parted, so NaN there is not by itself a break-up);
- from ``fields.h5`` (unless ``--no-fields``): ``row rough.``, the largest RMS spread, over
  ``dx``, of the gas's outermost row (the ``N`` gas particles farthest out, along ``y`` for a
  planar run, from the gas's centroid for a circular one; ``N`` the size of that row at
  ``t = 0``), a roughness that does not depend on the gap; and ``crossed``, the output frames
  in which a gas particle lies farther out than the innermost liquid particle.

A run that stopped early (exit 3: no ``summary.json``) is tabulated up to its last output; its
wall time and rate then come from ``series.csv``.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread per rank

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cisph_par import GAS, LIQUID, analysis, config, rp
from cisph_par.errors import CisphError
from cisph_par.validate import read_series

_CIRCULAR = ("rp_circular", "rp_spherical", "rp_spherical_shell")


def frame_measures(run: Path, model: str, dx: float, dim: int) -> dict:
    """Per output frame of ``fields.h5``: time, the gas's outermost-row spread over ``dx``, and
    whether a gas particle lies beyond the innermost liquid particle (see the module's doc)."""
    os.environ.setdefault("H5PY_ALWAYS_USE_MPI", "1")
    import h5py
    ts, rough, crossed = [], [], []
    n_row = None
    with h5py.File(run / "fields.h5", "r") as f:
        names = sorted((k for k in f if k.startswith("step")), key=lambda k: f[k].attrs["t"])
        for name in names:
            g = f[name]
            x, ph = g["x"][:, :dim], g["phase"][:]   # x is stored with 3 components
            gas, liq = x[ph == GAS], x[ph == LIQUID]
            if len(gas) == 0 or len(liq) == 0:
                continue
            if model in _CIRCULAR:
                c = gas.mean(axis=0)
                dg, dl = np.linalg.norm(gas - c, axis=1), np.linalg.norm(liq - c, axis=1)
            else:
                dg, dl = gas[:, -1], liq[:, -1]
            if n_row is None:   # the outermost gas row at the first frame
                n_row = int(np.count_nonzero(dg > dg.max() - 0.5 * dx))
            top = np.sort(dg)[-n_row:]
            ts.append(float(g.attrs["t"]))
            rough.append(float(np.std(top)) / dx)
            crossed.append(bool(dg.max() > dl.min()))
    return {"t": np.array(ts), "row": np.array(rough), "crossed": np.array(crossed),
            "n_row": n_row}


def _rng(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    return f"{x.min():.3f}..{x.max():.3f}" if x.size else "-"


def _max(x: np.ndarray) -> float:
    x = np.abs(x[np.isfinite(x)])
    return float(x.max()) if x.size else math.nan


def table(run: Path, period: float | None = None, fields: bool = True) -> str:
    cfg = config.load(run / "scene.toml")
    s = read_series(run / "series.csv")
    prob = rp.problem_from_config(cfg)
    if prob is None:
        raise ValueError(f"{run}: the scene has no reference")
    T = float(period or cfg.ambient.period)
    t = s["t"]
    t_last = float(np.nanmax(t))
    ref = rp.solve(prob, t_last)
    R_ref = np.interp(t, ref.t, ref.R)
    summ_path = run / "summary.json"
    summ = json.loads(summ_path.read_text()) if summ_path.is_file() else None
    t_end = float(cfg.time.t_end)
    fm = frame_measures(run, prob.model, cfg.scene.dx, cfg.scene.dim) if fields and (run / "fields.h5").is_file() else None
    ratio = cfg.phases["liquid"].rho / cfg.phases["gas"].rho
    if summ is not None:
        wall, steps, rate = summ["wall_time_s"], summ["steps"], summ["particle_steps_per_s_per_rank"]
        ranks, particles = summ["ranks"], summ["particles"]
        status = f"reached t = {t_last:g}" + (" (t_end)" if abs(t_last - t_end) < 1e-9 else "")
    else:
        wall, steps = float(s["wall_time"][-1]), int(s["step"][-1])
        ranks = "?"
        particles = None
        if (run / "fields.h5").is_file():
            os.environ.setdefault("H5PY_ALWAYS_USE_MPI", "1")
            import h5py
            with h5py.File(run / "fields.h5", "r") as f:
                particles = int(next(f[k].attrs["n"] for k in f if k.startswith("step")))
        rate = steps * particles / wall if particles and wall > 0 else math.nan
        status = f"STOPPED at the output t = {t_last:g} of t_end = {t_end:g} (no summary.json)"
    amp = cfg.ambient.amplitude if cfg.ambient.form == "sine" else None
    lines = [f"## {run}",
             "",
             f"{cfg.scene.name}: {ratio:g}:1, dx {cfg.scene.dx:g}, ambient amplitude {amp}, "
             f"period {T:g}; ranks {ranks}, particles {particles}; {status}; {steps} steps, "
             f"wall {wall:.0f} s, {rate:,.0f} particle-steps/s/rank"
             + (f"; row roughness over the {fm['n_row']} outermost gas particles" if fm else ""),
             "",
             "| period | window | e_R | e_P | R run | R RP | max abs drift | max mixing | "
             "roughness start -> max | row rough. max | crossed |",
             "|---:|---|---:|---:|---|---|---:|---:|---|---:|---:|"]
    n_per = int(math.ceil(t_last / T - 1e-9))
    wins = [(k + 1, k * T, min((k + 1) * T, t_last)) for k in range(n_per)]
    wins.append(("all", 0.0, t_last))
    for k, t0, t1 in wins:
        sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        if np.count_nonzero(sel) < 2:
            continue
        eR = analysis.errors(t, s["R"], ref.t, ref.R, (t0, t1))
        eP = analysis.errors(t, s["P_B"], ref.t, ref.P_B, (t0, t1))
        rough = s.get("roughness", np.full_like(t, np.nan))[sel]
        nan_r = int(np.count_nonzero(~np.isfinite(rough)))
        r_txt = f"{rough[0]:.3f} -> {_max(rough):.3f}" + (f" (nan x{nan_r})" if nan_r else "")
        drift = _max(s.get("liquid_volume_drift", np.full_like(t, np.nan))[sel])
        mix = _max(s.get("mixing", np.full_like(t, np.nan))[sel])
        if fm is not None:
            fs = (fm["t"] >= t0 - 1e-9) & (fm["t"] <= t1 + 1e-9)
            row = f"{_max(fm['row'][fs]):.3f}" if np.any(fs) else "-"
            cr = f"{int(np.count_nonzero(fm['crossed'][fs]))}/{int(np.count_nonzero(fs))}"
        else:
            row = cr = "-"
        partial = "" if (k == "all" or abs((t1 - t0) - T) < 1e-9) else " (part)"
        lines.append(f"| {k} | [{t0:g}, {t1:g}]{partial} | {eR['e_2']:.4f} | {eP['e_2']:.4f} | "
                     f"{_rng(s['R'][sel])} | {_rng(R_ref[sel])} | {drift:.1e} | {mix:.4f} | "
                     f"{r_txt} | {row} | {cr} |")
    return "\n".join(lines)


def main(argv: list) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--period", type=float, default=None,
                    help="the period of the table's rows (default: the scene's ambient.period)")
    ap.add_argument("--no-fields", action="store_true", help="skip the fields.h5 measures")
    a = ap.parse_args(argv)
    for run in a.runs:
        try:
            print(table(run, a.period, not a.no_fields))
        except (ValueError, CisphError) as exc:      # one line naming the run, exit 2
            print(f"long_runs.py: {exc}", file=sys.stderr)
            return 2
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
