"""``sweep``: speed against error. The scene at each resolution (and solver tolerance,
Courant number and gas sub-steps), one run directory each, then a table and a plot of wall time against ``e_R``
and ``e_P`` with the observed order of convergence between successive resolutions.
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


# the sweep's axes besides dx: option -> (scene key, parser, how a row prints it)
AXES = {"rtol": ("solver.rtol", float, "{:.0e}"), "cfl": ("time.cfl", float, "{:g}"),
        "substeps": ("time.substeps", int, "{:d}")}


def _ints(text: str, name: str) -> list:
    vals = _floats(text, name)
    if any(v != int(v) for v in vals):
        raise InputError(f"--{name}: values must be whole numbers, got '{text}'")
    return [int(v) for v in vals]


def _order(rows: list, key: str) -> list:
    """Observed order ``log(e_i / e_{i+1}) / log(dx_i / dx_{i+1})`` along the resolutions (of
    the same tolerance, Courant number and sub-steps)."""
    out = [float("nan")]
    for a, b in zip(rows, rows[1:]):
        ea, eb = a.get(key), b.get(key)
        ok = (ea and eb and ea > 0 and eb > 0 and a["dx"] != b["dx"]
              and all(a[k] == b[k] for k in AXES))
        out.append(math.log(ea / eb) / math.log(a["dx"] / b["dx"]) if ok else float("nan"))
    return out


def table(rows: list) -> str:
    """Markdown table of a sweep (rows by tolerance, Courant number and sub-steps, then coarse
    to fine): the steps are the liquid's (one PPE solve each), the gas steps are its
    sub-steps added (``time.substeps``, the most per liquid step)."""
    o_r, o_p = _order(rows, "e_R"), _order(rows, "e_P")
    lines = ["| dx | rtol | cfl | substeps | particles | steps (PPE solves) | gas steps | "
             "KSP its/solve | wall [s] | particle-steps/s/rank | e_R | order | e_P | order |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r, a, b in zip(rows, o_r, o_p):
        its = "" if r["ksp_its"] is None else f"{r['ksp_its']:.1f}"
        axes = " | ".join(fmt.format(r[k]) for k, (_, _, fmt) in AXES.items())
        lines.append(f"| {r['dx']:g} | {axes} | {r['particles']} | {r['steps']} | "
                     f"{r['gas_steps']} | {its} | "
                     f"{r['wall']:.1f} | {r['rate']:.3g} | {r['e_R']:.4f} | {a:.2f} | "
                     f"{r['e_P']:.4f} | {b:.2f} |")
    return "\n".join(lines)


def plot(rows: list, path: Path, title: str) -> None:
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.subplots()
    vary = [k for k in AXES if len({r[k] for r in rows}) > 1]     # what else a label names
    for key, mark in (("e_R", "o-"), ("e_P", "s--")):
        ax.loglog([r["wall"] for r in rows], [r[key] for r in rows], mark, label=key)
        for r in rows:
            ax.annotate(", ".join([f"dx={r['dx']:g}"] + [f"{k}={r[k]:g}" for k in vary]),
                        (r["wall"], r[key]), fontsize=7)
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("error against the reference")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def _label(dx: float, axes: dict) -> str:
    return ", ".join([f"dx = {dx:g}"] + [f"{k} = {AXES[k][2].format(v)}" for k, v in axes.items()
                                         if v is not None])


def _one_run(cfg: config.Config, args, petsc_args: list, comm, out: Path, dx: float,
             axes: dict) -> dict | None:
    """One run of the sweep and its row (None when a signal stopped it); ``axes`` maps each
    of :data:`AXES` to its value here (None: the scene's)."""
    from .runner import run
    sets = list(args.set) + [f"scene.dx={dx!r}"]
    name = f"dx{dx:g}"
    for k, v in axes.items():
        if v is not None:
            sets.append(f"{AXES[k][0]}={v!r}")
            name += f"_{k}{AXES[k][2].format(v)}"
    sub = config.load(cfg.source, tuple(sets))
    run_dir = out / name
    ns = argparse.Namespace(out=str(run_dir), set=sets, restart=None, quiet=args.quiet,
                            overwrite=getattr(args, "overwrite", False))
    if comm.rank == 0:
        print(f"sweep: {_label(dx, axes)} -> {run_dir}", flush=True)
    rc = run(sub, ns, petsc_args, comm)
    if getattr(ns, "stopped", False):
        if comm.rank == 0:
            print(f"sweep: stopped during {_label(dx, axes)}; finished runs are in {out}")
        return None
    s = json.loads((run_dir / "summary.json").read_text()) if comm.rank == 0 else {}
    e = s.get("errors") or {}
    return {"dx": dx, "rtol": sub.solver.rtol, "cfl": sub.time.cfl,
            "substeps": sub.time.substeps, "particles": s.get("particles"),
            "steps": s.get("steps"), "gas_steps": (s.get("steps") or 0) + s.get("gas_substeps", 0),
            "ksp_its": s.get("ksp_its_mean"),
            "wall": s.get("wall_time_s", float("nan")),
            "rate": s.get("particle_steps_per_s_per_rank", float("nan")),
            "e_R": e.get("e_R_2", float("nan")), "e_P": e.get("e_P_2", float("nan")),
            "missed": rc == MISSED_REFERENCE}


def cmd_sweep(cfg: config.Config, args, petsc_args: list, comm) -> int:
    """Run the scene at every ``--dx`` (and ``--rtol``, ``--cfl``, ``--substeps``); print and
    write the table and plot.
    Exit status 4 when a run missed the scene's ``reference.tolerance`` (the table is written
    all the same)."""
    import itertools
    dxs = _floats(args.dx, "dx")
    values = {k: ((_ints if parse is int else _floats)(getattr(args, k), k)
                  if getattr(args, k, None) else [None])
              for k, (_, parse, _) in AXES.items()}
    out = Path(args.out or f"runs/{cfg.scene.name}_sweep")
    rows, missed = [], []
    for combo in itertools.product(*values.values()):
        axes = dict(zip(values, combo))
        for dx in sorted(dxs, reverse=True):
            row = _one_run(cfg, args, petsc_args, comm, out, dx, axes)
            if row is None:         # a signal stopped it: no summary to read
                return 0
            if row.pop("missed"):
                missed.append(_label(dx, axes))
            rows.append(row)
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
