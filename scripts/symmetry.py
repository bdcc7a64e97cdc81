"""How far a run of a ring-packed scene departs from its packing's symmetry, output by output.

    python scripts/symmetry.py RUN_DIR [--fold 6] [--every 4]

The 6-fold ring packing (``scene.rings``) maps onto itself under a 60-degree turn, and so does
everything the scene does to it, so a shape mode below 6 can only start from round-off (the
iterative PPE solve, the order of sums, the ranks' split). For each output time of
``RUN_DIR/fields.h5`` this prints, per phase, the largest distance between a particle turned
by ``360/fold`` degrees and its partner's position (over ``dx``) and the same for the velocity
(over the run's largest speed at that time); partners are matched on the first output by
position and followed by global id. Round-off keeps both near 1e-9; a growth of many decades
over some phase of the forcing is an instability of the computation, not of the physics
(whose solution keeps the symmetry).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy: one BLAS thread

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

from cisph_par import GAS, LIQUID, config
from cisph_par.analysis import asymmetry, rotation_partner


def _outputs(f: h5py.File) -> list:
    return sorted((k for k in f if k.startswith("step")), key=lambda k: f[k].attrs["t"])


def _read(group) -> tuple:
    order = np.argsort(group["gid"][:])
    return tuple(group[name][:][order] for name in ("x", "v", "phase"))


def main(argv: list) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--fold", type=int, default=6)
    ap.add_argument("--every", type=int, default=1, help="every n-th output")
    ap.add_argument("--center", type=float, nargs=2, default=(0.0, 0.0))
    args = ap.parse_args(argv)
    run = Path(args.run)
    dx = config.load(run / "scene.toml").scene.dx
    with h5py.File(run / "fields.h5", "r") as f:
        keys = _outputs(f)
        x0 = _read(f[keys[0]])[0]
        partner = rotation_partner(x0, args.fold, args.center, tol=1e-6 * dx)
        print(f"{run}: {np.mean(partner >= 0):.0%} of {len(x0)} particles have a partner "
              f"under a {360 / args.fold:g}-degree turn")
        print("| t | gas x / dx | liquid x / dx | gas v / v_max | liquid v / v_max |")
        print("|---:|---:|---:|---:|---:|")
        for k in keys[::args.every]:
            x, v, ph = _read(f[k])
            ax, av = asymmetry(x, v, partner, args.fold, args.center)
            vmax = max(float(np.max(np.linalg.norm(v, axis=1))), 1e-300)
            cells = []
            for scale, a in ((dx, ax), (vmax, av)):
                for p in (GAS, LIQUID):
                    sel = (ph == p) & np.isfinite(a)
                    cells.append(f"{np.max(a[sel]) / scale:.1e}" if sel.any() else "-")
            print(f"| {f[k].attrs['t']:.1f} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
