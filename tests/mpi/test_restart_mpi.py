"""Checkpoint and restart: a run to T equals a run to T/2 restarted to T — on the same number
of ranks to 1e-10, and on another number of ranks (all ranks -> 1, 1 -> all) to the solver's
tolerance. The one-rank runs go through :func:`cisph_par.runner.run` on ``COMM_SELF`` of rank 0
while the other ranks wait, so no second ``mpirun`` is needed."""
import shutil
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import config, runner
from cisph_par.cli import _parser, main

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD
SCENE = str(ROOT / "config" / "planar_rp_1000.toml")
COMMON = ["--set", "scene.dx=0.1", "--set", "time.output_interval=0.05",
          "--set", "solver.rtol=1e-12", "--quiet"]


def _args(out, t_end, *extra) -> list:
    return ["run", SCENE, "--out", str(out), "--set", f"time.t_end={t_end}", *COMMON, *extra]


def _on_one_rank(argv: list) -> None:
    """``python -m cisph_par run ...`` on rank 0 alone; every rank gets the exit status."""
    rc = None
    if COMM.rank == 0:
        args = _parser().parse_args(argv)
        rc = runner.run(config.load(args.scene, tuple(args.set)), args, [], MPI.COMM_SELF)
    assert COMM.bcast(rc) == 0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``full``: to 0.3 on all ranks; ``half0``: a copy of a run to 0.15 on all ranks."""
    base = Path(COMM.bcast(str(tmp_path_factory.mktemp("restart")) if COMM.rank == 0 else None))
    assert main(_args(base / "full", 0.3)) == 0
    assert main(_args(base / "half", 0.15)) == 0
    if COMM.rank == 0:
        shutil.copytree(base / "half", base / "half0")
    COMM.barrier()
    return base


def _compare(a_dir: Path, b_dir: Path, rtol: float, same_ranks: bool) -> None:
    """Row for row, every column but wall_time, each to ``rtol`` of the column's largest
    magnitude (the liquid volume drift and the roughness sit at round-off around 0).
    ksp_its only on one rank: GAMG depends on the partition, and a restart partitions the
    particles afresh (on 3 ranks one step after the restart takes one iteration more)."""
    a = np.genfromtxt(a_dir / "series.csv", delimiter=",", names=True)
    b = np.genfromtxt(b_dir / "series.csv", delimiter=",", names=True)
    assert a.dtype.names == b.dtype.names
    assert len(a) == len(b) == 7                     # t = 0, 0.05, ..., 0.3: no duplicate, no gap
    assert np.allclose(a["t"], b["t"], rtol=0, atol=1e-12)
    assert np.array_equal(a["step"], b["step"])
    for col in a.dtype.names:
        if col in ("wall_time", "step") or (col == "ksp_its" and not (same_ranks
                                                                      and COMM.size == 1)):
            continue
        tol = rtol * np.max(np.abs(a[col])) + 1e-12
        bad = np.flatnonzero(~(np.abs(b[col] - a[col]) <= tol))
        assert bad.size == 0, (col, a["t"][bad], a[col][bad], b[col][bad])


def _needs_two_ranks():
    if COMM.size == 1:
        pytest.skip("on 1 rank, 'all ranks' is one rank: the same-count restart above covers it; "
                    "another rank count needs mpirun -n 2 or more")


def test_restart_continues_the_same_run(runs):
    half = runs / "half"
    assert main(_args(half, 0.3, "--restart", str(half / "checkpoint.h5"))) == 0
    COMM.barrier()
    _compare(runs / "full", half, 1e-10, same_ranks=True)


def test_restart_on_one_rank_from_all_ranks(runs):
    _needs_two_ranks()
    out = runs / "to_one"
    if COMM.rank == 0:
        shutil.copytree(runs / "half0", out)
    _on_one_rank(_args(out, 0.3, "--restart", str(out / "checkpoint.h5")))
    _compare(runs / "full", out, 1e-8, same_ranks=False)


def test_restart_on_all_ranks_from_one_rank(runs):
    _needs_two_ranks()
    out = runs / "from_one"
    _on_one_rank(_args(out, 0.15))
    assert main(_args(out, 0.3, "--restart", str(out / "checkpoint.h5"))) == 0
    COMM.barrier()
    _compare(runs / "full", out, 1e-8, same_ranks=False)
