"""Output and restart: parallel HDF5 fields + XDMF index, checkpoints, the series CSV.

Importing this package selects Debian's MPI build of h5py (it needs ``H5PY_ALWAYS_USE_MPI``
set before ``import h5py`` when not under mpirun) and never imports PETSc.
"""
import os

os.environ.setdefault("H5PY_ALWAYS_USE_MPI", "1")

from .checkpoint import checkpoint_meta, load_checkpoint, save_checkpoint  # noqa: E402
from .fields import FieldWriter  # noqa: E402
from .series import SeriesWriter  # noqa: E402

__all__ = ["FieldWriter", "SeriesWriter", "save_checkpoint", "load_checkpoint",
           "checkpoint_meta"]
