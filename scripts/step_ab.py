#!/usr/bin/env python3
"""Benchmark: one step of a scene on two versions of the code, interleaved, as ratios.

    python scripts/step_ab.py --before f39455d [--after WORKTREE] [--rounds 4] \\
        --row "make run's scene" config/planar_rp_1000.toml 40 \\
        --row "single-rate" config/planar_rp_1000.toml 200 time.substeps=1 \\
        --row "4e4 particles" config/planar_rp_1000.toml 8 widen=40000 time.substeps=1

Each ``--row NAME SCENE STEPS [KEY=VALUE ...]`` is timed on one rank: a fresh process per
version and round builds the scene (``KEY=VALUE`` pairs go to ``--set``; ``widen=N`` widens
the planar bubble at ``dx = 0.05`` to about N particles as ``bench_step.py`` does), takes 3
warm-up steps, then times ``STEPS`` calls of ``Simulation.step``. A round's figure is its
fastest step (the least disturbed by the shared machine); the table gives each version's
range over the rounds and the median of the rounds' ratios after / before. ``--before`` is a
git commit, checked out in a temporary worktree; ``--after`` defaults to this checkout.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

WORKER = r'''
import json, sys, time
root, scene, steps, sets = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]
sys.path[:0] = [root + "/src", root + "/scripts"]
from mpi4py import MPI
from cisph_par import config
from cisph_par.integrator import Simulation
widen = [s for s in sets if s.startswith("widen=")]
sets = [s for s in sets if not s.startswith("widen=")]
if widen:
    from bench_step import scene_overrides, width_for
    sets = scene_overrides(0.05, width_for(scene, 0.05, int(float(widen[0][6:])))) + sets
sim = Simulation(config.load(scene, sets), MPI.COMM_WORLD, [])
for _ in range(3):
    sim.step()
times = []
for _ in range(steps):
    t0 = time.perf_counter()
    sim.step()
    times.append(time.perf_counter() - t0)
print(json.dumps({"n": int(sim.parts.n_owned), "fastest": min(times)}))
'''


def time_row(tree: str, scene: str, steps: int, sets: list) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", WORKER, tree, os.path.join(tree, scene),
                          str(steps), *sets], capture_output=True, text=True, env=env)
    if out.returncode:
        sys.exit(f"step_ab: {scene} failed in {tree}:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="git commit of the 'before' version")
    ap.add_argument("--after", default=ROOT, help="a source tree (default: this checkout)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--row", nargs="+", action="append", required=True,
                    metavar="NAME SCENE STEPS [KEY=VALUE]")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="step_ab_") as tmp:
        before = os.path.join(tmp, "before")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", before, args.before],
                       check=True, capture_output=True)
        try:
            print("| scene | particles | before step [ms] | after step [ms] | after / before |")
            print("|---|---:|---:|---:|---:|")
            for name, scene, steps, *sets in args.row:
                res = {"before": [], "after": []}
                for _ in range(args.rounds):
                    for key, tree in (("before", before), ("after", args.after)):
                        r = time_row(tree, scene, int(steps), sets)
                        res[key].append(1e3 * r["fastest"])
                ratio = statistics.median(a / b for a, b in zip(res["after"], res["before"]))
                span = {k: f"{min(v):.1f}–{max(v):.1f}" for k, v in res.items()}
                print(f"| {name} | {r['n']:,} | {span['before']} | {span['after']} | "
                      f"{ratio:.2f} |", flush=True)
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", before],
                           capture_output=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
