"""Domain decomposition (RCB), migration and halo (ghost) exchange over MPI."""
from .decomp import Decomposition, rcb
from .exchange import Halo, build_halo, distribute, migrate

__all__ = ["Decomposition", "rcb", "Halo", "build_halo", "distribute", "migrate"]
