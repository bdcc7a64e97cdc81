"""``sweep``: speed against error. The scene at each resolution (and solver tolerance), one run
directory each, then a table and a plot of wall time against ``e_R`` and ``e_P`` with the
observed order of convergence between successive resolutions.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from . import config
from .errors import MISSED_REFERENCE, InputError


def _floats(text: str, name: str) -> list:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"--{name}: must be comma-separated numbers, got '{text}'") from None
    if not vals or any(not (v > 0 and math.isfinite(v)) for v in vals):
        raise InputError(f"--{name}: values must be finite and > 0, got '{text}'")
    return vals


def _order(rows: list, key: str) -> list:
    """Observed order ``log(e_i / e_{i+1}) / log(dx_i / dx_{i+1})`` along the resolutions."""
    out = [float("nan")]
    for a, b in zip(rows, rows[1:]):
        ea, eb = a.get(key), b.get(key)
        ok = ea and eb and ea > 0 and eb > 0 and a["dx"] != b["dx"]
        out.append(math.log(ea / eb) / math.log(a["dx"] / b["dx"]) if ok else float("nan"))
    return out


def table(rows: list) -> str:
    """Markdown table of a sweep (rows sorted by tolerance, then coarse to fine)."""
    o_r, o_p = _order(rows, "e_R"), _order(rows, "e_P")
    lines = ["| dx | rtol | particles | steps | wall [s] | particle-steps/s/rank | e_R | order | "
             "e_P | order |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r, a, b in zip(rows, o_r, o_p):
        lines.append(f"| {r['dx']:g} | {r['rtol']:.0e} | {r['particles']} | {r['steps']} | "
                     f"{r['wall']:.1f} | {r['rate']:.3g} | {r['e_R']:.4f} | {a:.2f} | "
                     f"{r['e_P']:.4f} | {b:.2f} |")
    return "\n".join(lines)


def plot(rows: list, path: Path, title: str) -> None:
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.subplots()
    for key, mark in (("e_R", "o-"), ("e_P", "s--")):
        ax.loglog([r["wall"] for r in rows], [r[key] for r in rows], mark, label=key)
        for r in rows:
            ax.annotate(f"dx={r['dx']:g}", (r["wall"], r[key]), fontsize=7)
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("error against the reference")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def cmd_sweep(cfg: config.Config, args, petsc_args: list, comm) -> int:
    """Run the scene at every ``--dx`` (and ``--rtol``); print and write the table and plot.
    Exit status 4 when a run missed the scene's ``reference.tolerance`` (the table is written
    all the same)."""
    from .runner import run
    dxs = _floats(args.dx, "dx")
    rtols = _floats(args.rtol, "rtol") if args.rtol else [cfg.solver.rtol]
    out = Path(args.out or f"runs/{cfg.scene.name}_sweep")
    rows, missed = [], []
    for rtol in rtols:
        for dx in sorted(dxs, reverse=True):
            sets = list(args.set) + [f"scene.dx={dx!r}", f"solver.rtol={rtol!r}"]
            sub = config.load(cfg.source, tuple(sets))
            run_dir = out / f"dx{dx:g}_rtol{rtol:.0e}"
            ns = argparse.Namespace(out=str(run_dir), set=sets, restart=None, quiet=args.quiet,
                                    overwrite=getattr(args, "overwrite", False))
            if comm.rank == 0:
                print(f"sweep: dx = {dx:g}, rtol = {rtol:.0e} -> {run_dir}", flush=True)
            if run(sub, ns, petsc_args, comm) == MISSED_REFERENCE:
                missed.append(f"dx = {dx:g}, rtol = {rtol:.0e}")
            if getattr(ns, "stopped", False):     # a signal stopped it: no summary to read
                if comm.rank == 0:
                    print(f"sweep: stopped during dx = {dx:g}; finished runs are in {out}")
                return 0
            s = json.loads((run_dir / "summary.json").read_text()) if comm.rank == 0 else {}
            e = s.get("errors") or {}
            rows.append({"dx": dx, "rtol": rtol, "particles": s.get("particles"),
                         "steps": s.get("steps"), "wall": s.get("wall_time_s", float("nan")),
                         "rate": s.get("particle_steps_per_s_per_rank", float("nan")),
                         "e_R": e.get("e_R_2", float("nan")), "e_P": e.get("e_P_2", float("nan"))})
    if comm.rank == 0:
        text = table(rows)
        print(text, flush=True)
        (out / "sweep.md").write_text(text + "\n")
        (out / "sweep.json").write_text(json.dumps(rows, indent=2))
        plot(rows, out / "sweep.png", f"{cfg.scene.name}: speed against error")
        if missed:
            print(f"cisph_par: missed reference.tolerance at {'; '.join(missed)}",
                  file=sys.stderr, flush=True)
    return MISSED_REFERENCE if missed else 0
