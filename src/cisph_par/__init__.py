"""cisph_par: MPI-parallel compressible-incompressible SPH (Nair & Tomar) on PETSc.

Importing the package does not import PETSc; only the PPE and the options do.
"""
__version__ = "0.1.0"

# Phase codes carried by every particle (int field ``phase``).
LIQUID, GAS, WALL = 0, 1, 2
PHASE_CODES = {"liquid": LIQUID, "gas": GAS, "wall": WALL}
