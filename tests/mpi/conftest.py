"""MPI tests: run as `mpirun -n N python -m pytest tests/mpi` (CI uses N = 2; 1, 3, 4 also pass).

Every assertion compares data that all ranks hold (gathered first), so a failure is seen by
all ranks at once and no rank is left waiting in a collective call.
"""
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("H5PY_ALWAYS_USE_MPI", "1")


def pytest_runtest_logreport(report):
    """A failed test on one rank may leave the others waiting in a collective call: print the
    failure, then end the whole MPI job rather than let CI hang."""
    if report.failed:
        from mpi4py import MPI
        if MPI.COMM_WORLD.size > 1:
            msg = (f"\n[rank {MPI.COMM_WORLD.rank}] {report.nodeid} failed:\n"
                   f"{report.longreprtext[-4000:]}\naborting the MPI job\n")
            os.write(2, msg.encode())       # fd 2: pytest may be capturing sys.stderr
            MPI.COMM_WORLD.Abort(1)

