"""Before/after benchmark: run scenes one after the other on the current code, print a table.

    python scripts/before_after.py --root runs/ba \
        --row p1000 config/planar_rp_1000.toml \
        --row p1000_dx005 config/planar_rp_1000.toml scene.dx=0.05 \
        [--np 1] [--before before.json] [--reuse] [--json results.json]

Each ``--row NAME SCENE [KEY=VALUE ...]`` is one run (the KEY=VALUE pairs go to ``--set``),
written to ``ROOT/NAME``. Runs go one at a time (a shared machine). ``--reuse`` reads a finished
run directory instead of running it again. ``--before`` takes a JSON ``{row name: {"e_R": ..,
"e_P": ..}}`` and adds before-columns and the ratio after/before. It only orchestrates runs:
everything per particle happens in ``cisph_par run``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
NAN = float("nan")


def series_max(path: Path, col: str, absolute: bool = True) -> float:
    """Largest (absolute) value of one series.csv column; nan without it."""
    if not path.is_file():
        return NAN
    best = NAN
    with path.open() as fh:
        for row in csv.DictReader(fh):
            try:
                v = float(row[col])
            except (KeyError, TypeError, ValueError):
                continue
            v = abs(v) if absolute else v
            best = v if math.isnan(best) else max(best, v)
    return best


def run_row(name: str, scene: str, sets: list[str], root: Path, np_: int, reuse: bool,
            extra: list[str]) -> dict:
    """Run one row (or reuse its directory) and collect its numbers."""
    out = root / name
    rc, t_outer = 0, NAN
    if not (reuse and (out / "summary.json").is_file()):
        cmd = [sys.executable, "-m", "cisph_par", "run", scene, "--out", str(out), "--quiet"]
        for s in sets:
            cmd += ["--set", s]
        cmd += extra
        if np_ > 1:
            cmd = ["mpirun", "-n", str(np_)] + cmd
        print("$ " + " ".join(cmd), file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, env={**os.environ, **ENV}).returncode
        t_outer = time.perf_counter() - t0
        (out / "before_after_rc.txt").write_text(f"{rc} {t_outer:.2f}\n")
    elif (out / "before_after_rc.txt").is_file():
        rc_s, t_s = (out / "before_after_rc.txt").read_text().split()
        rc, t_outer = int(rc_s), float(t_s)
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    e = s.get("errors", {})
    steps = s.get("steps", NAN)
    wall = s.get("wall_time_s", NAN)
    dx = next((v.split("=", 1)[1] for v in sets if v.startswith("scene.dx=")), None)
    if dx is None:
        import tomllib
        dx = str(tomllib.loads(Path(scene).read_text())["scene"]["dx"])
    return {"name": name, "scene": Path(scene).stem, "sets": sets, "dx": dx, "ranks": np_,
            "rc": rc, "wall_outer": t_outer, "steps": steps, "wall": wall,
            "ms_step": 1e3 * wall / steps if steps and steps == steps else NAN,
            "rate": s.get("particle_steps_per_s_per_rank", NAN), "t_end": s.get("t_end", NAN),
            "e_R": e.get("e_R_2", NAN), "e_P": e.get("e_P_2", NAN), "window": s.get("window"),
            "t_last": series_max(out / "series.csv", "t", absolute=False),
            "drift": series_max(out / "series.csv", "liquid_volume_drift"),
            "mixing": series_max(out / "series.csv", "mixing")}


def fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return format(v, spec)


def table(rows: list[dict], before: dict) -> str:
    head = ["row", "scene", "dx", "ranks", "rc", "t reached", "steps", "wall [s]", "ms/step",
            "particle-steps/s/rank", "e_R", "e_P", "max liq. vol. drift", "max mixing"]
    if before:
        head += ["e_R before", "e_P before", "e_R after/before", "e_P after/before"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 3 + "---:|" * (len(head) - 3)]
    for r in rows:
        cells = [r["name"], r["scene"], r["dx"], str(r["ranks"]), str(r["rc"]),
                 fmt(r["t_last"], ".4g"), fmt(r["steps"], "d"), fmt(r["wall"], ".1f"),
                 fmt(r["ms_step"], ".2f"), fmt(r["rate"], ".3g"), fmt(r["e_R"], ".4f"),
                 fmt(r["e_P"], ".4f"), fmt(r["drift"], ".1e"), fmt(r["mixing"], ".3f")]
        if before:
            b = before.get(r["name"], {})
            bR, bP = b.get("e_R", NAN), b.get("e_P", NAN)
            cells += [fmt(bR, ".4f"), fmt(bP, ".4f"),
                      fmt(r["e_R"] / bR if bR else NAN, ".3f"),
                      fmt(r["e_P"] / bP if bP else NAN, ".3f")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--row", action="append", nargs="+", default=[], metavar="NAME SCENE [K=V]",
                    help="a row: its name, the scene file, then --set overrides (repeatable)")
    ap.add_argument("--root", type=Path, default=Path("runs/before_after"),
                    help="run directories go to ROOT/NAME")
    ap.add_argument("--np", type=int, default=1, help="ranks per run (mpirun when > 1)")
    ap.add_argument("--before", type=Path, help="JSON {row name: {e_R:.., e_P:..}}")
    ap.add_argument("--reuse", action="store_true", help="read finished run directories")
    ap.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    ap.add_argument("--petsc", default="", help="PETSc options for every run, one string")
    args = ap.parse_args(argv)
    if not args.row:
        ap.error("give at least one --row NAME SCENE [KEY=VALUE ...]")
    before = json.loads(args.before.read_text()) if args.before else {}
    args.root.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in args.row:
        if len(spec) < 2:
            ap.error(f"--row {' '.join(spec)}: needs NAME and SCENE")
        rows.append(run_row(spec[0], spec[1], spec[2:], args.root, args.np, args.reuse,
                            args.petsc.split()))
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
    print(table(rows, before))
    return 0


if __name__ == "__main__":
    sys.exit(main())
