"""Checkpoint and restart: a run to T equals a run to T/2 restarted to T."""
from pathlib import Path

import numpy as np
from mpi4py import MPI

from cisph_par.cli import main

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD
SCENE = str(ROOT / "config" / "planar_rp_1000.toml")
COMMON = ["--set", "scene.dx=0.1", "--set", "time.output_interval=0.05",
          "--set", "solver.rtol=1e-12", "--quiet"]


def _tmp(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("restart")) if COMM.rank == 0 else None
    return Path(COMM.bcast(d))


def test_restart_continues_the_same_run(tmp_path_factory):
    base = _tmp(tmp_path_factory)
    full, half = base / "full", base / "half"
    assert main(["run", SCENE, "--out", str(full), "--set", "time.t_end=0.3", *COMMON]) == 0
    assert main(["run", SCENE, "--out", str(half), "--set", "time.t_end=0.15", *COMMON]) == 0
    assert main(["run", SCENE, "--out", str(half), "--set", "time.t_end=0.3",
                 "--restart", str(half / "checkpoint.h5"), *COMMON]) == 0
    COMM.barrier()
    a = np.genfromtxt(full / "series.csv", delimiter=",", names=True)
    b = np.genfromtxt(half / "series.csv", delimiter=",", names=True)
    assert len(a) == len(b) == 7                     # t = 0, 0.05, ..., 0.3: no duplicate, no gap
    assert np.allclose(a["t"], b["t"], rtol=0, atol=1e-12)
    for col in ("R", "P_B", "kinetic_energy"):
        assert abs(a[col][-1] - b[col][-1]) <= 1e-10 * abs(a[col][-1]), col
