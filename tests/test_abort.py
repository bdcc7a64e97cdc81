"""An unexpected exception on one rank ends the whole MPI job quickly, never a hang."""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PLANT = """
import sys
from mpi4py import MPI
import cisph_par.runner as runner
real = runner.run
def planted(cfg, args, petsc_args, comm):
    if comm.rank == 1:
        raise RuntimeError("planted failure on rank 1")
    comm.barrier()          # rank 0 would wait here for ever without the abort
    return real(cfg, args, petsc_args, comm)
runner.run = planted
from cisph_par.cli import main
sys.exit(main(["run", "config/planar_rp_1000.toml", "--out", sys.argv[1], "--quiet"]))
"""


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")
def test_exception_on_one_rank_ends_the_job(tmp_path):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    t0 = time.monotonic()
    p = subprocess.run(["mpirun", "--oversubscribe", "-n", "2", sys.executable, "-c", PLANT,
                        str(tmp_path / "run")], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=60)
    assert p.returncode != 0
    assert "planted failure on rank 1" in p.stderr
    assert time.monotonic() - t0 < 30
