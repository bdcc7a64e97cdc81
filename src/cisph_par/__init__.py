"""cisph_par: MPI-parallel compressible-incompressible SPH (Nair & Tomar) on PETSc.

Importing the package does not import PETSc; only the PPE and the options do.
"""
import os as _os

# One BLAS thread per MPI rank: the step calls LAPACK only on tiny (2x2, 3x3) batches, and
# OpenBLAS's own threads spin against the ranks (and anything else on the cores), which slows
# the curvature pass many times over (docs/validation.md, "Surface tension and shifting in a
# step"). Set before numpy loads when the package is imported first (python -m cisph_par); a
# user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

# Phase codes carried by every particle (int field ``phase``).
LIQUID, GAS, WALL = 0, 1, 2
PHASE_CODES = {"liquid": LIQUID, "gas": GAS, "wall": WALL}
