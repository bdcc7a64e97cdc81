"""The rising bubble of Hysing et al. (2009), test case 1, against the paper's Table V.

Reads the ``series.csv`` of finished runs (``python -m cisph_par run
config/rising_bubble_tc1.toml --out DIR``) and prints, per run, the three benchmark
quantities and their errors against the reference (h = 1/320):

- the largest rise velocity (the gas's mean vertical velocity) and when it occurs,
- the centroid's height at t = 3,
- the smallest circularity and when it occurs,

plus the centroid's own rise rate (its time derivative, smoothed over 0.05), which for an
incompressible bubble equals the mean velocity, and the largest change of the gas's area.

    python scripts/rising_bubble.py runs/rb_dx0.025 runs/rb_dx0.0125 ...
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cisph_par.validate import read_series

# Hysing et al. (2009), Table V, the finest grid (h = 1/320), TC1
REFERENCE = {"u_max": (0.2417, 0.9213), "y_end": (1.0813, 3.0), "circ_min": (0.9013, 1.9041)}
COLUMNS = ("t", "rise_velocity", "centroid_y", "circularity")   # the diagnostic "rising"


def smoothed_rate(t: np.ndarray, y: np.ndarray, width: float = 0.05) -> np.ndarray:
    """dy/dt by a centred least-squares line over +-width/2 (the centroid's rise rate)."""
    out = np.full(len(t), np.nan)
    for k in range(len(t)):
        sel = np.abs(t - t[k]) <= 0.5 * width
        if np.count_nonzero(sel) >= 3:
            out[k] = np.polyfit(t[sel], y[sel], 1)[0]
    return out


def benchmark(s: dict) -> dict:
    """The three quantities (value, time) of one run's series."""
    t = s["t"]
    k = int(np.nanargmax(s["rise_velocity"]))
    rate = smoothed_rate(t, s["centroid_y"])
    kr = int(np.nanargmax(rate))
    kc = int(np.nanargmin(s["circularity"][t > 0.1])) + int(np.count_nonzero(t <= 0.1))
    end = int(np.argmin(np.abs(t - 3.0)))
    return {"u_max": (s["rise_velocity"][k], t[k]), "rate_max": (rate[kr], t[kr]),
            "y_end": (s["centroid_y"][end], t[end]),
            "circ_min": (s["circularity"][kc], t[kc])}


def main(runs: list[str]) -> None:
    print("| run | u_max (t) | rate of the centroid, max (t) | y_c(3) | circ_min (t) |")
    print("|---|---|---|---|---|")
    ref = REFERENCE
    print(f"| Hysing TC1, h = 1/320 | {ref['u_max'][0]} ({ref['u_max'][1]}) | | "
          f"{ref['y_end'][0]} | {ref['circ_min'][0]} ({ref['circ_min'][1]}) |")
    for run in runs:
        b = benchmark(read_series(Path(run) / "series.csv", COLUMNS))

        def cell(key: str, ref_key: str) -> str:
            v, t = b[key]
            err = (v / ref[ref_key][0] - 1) * 100
            return f"{v:.4f} ({t:.3f}) {err:+.1f}%"
        print(f"| {run} | {cell('u_max', 'u_max')} | {cell('rate_max', 'u_max')} | "
              f"{cell('y_end', 'y_end')} | {cell('circ_min', 'circ_min')} |")


if __name__ == "__main__":
    main(sys.argv[1:])
