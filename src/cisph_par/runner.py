"""``run``: until the solver lands, a stand-in that builds, decomposes and exchanges ghosts."""
from __future__ import annotations

import time

import numpy as np

from . import GAS, LIQUID, WALL
from .config import Config
from .kernels import get_kernel
from .parallel import build_halo, distribute
from .scene import build


def run(cfg: Config, args, petsc_args: list, comm) -> int:
    t0 = time.perf_counter()
    init = build(cfg)
    parts, dec = distribute(init, comm, cfg)
    kern = get_kernel(cfg.scene.kernel, cfg.scene.dim)
    h = cfg.scene.h_factor * cfg.scene.dx
    halo = build_halo(parts, dec, comm, kern.support * h)
    counts = np.array([parts.n_owned, halo.n_ghost] +
                      [np.count_nonzero(parts.phase[:parts.n_owned] == c)
                       for c in (LIQUID, GAS, WALL)])
    every = comm.gather(counts)
    if comm.rank == 0:
        print(f"scene {cfg.scene.name}: {init.n} particles, dim {cfg.scene.dim}, "
              f"dx {cfg.scene.dx}, h {h:.4g}, {comm.size} rank(s)")
        for r, c in enumerate(every):
            print(f"  rank {r}: owned {c[0]} (liquid {c[2]}, gas {c[3]}, wall {c[4]}), "
                  f"ghosts {c[1]}")
        print(f"set-up {time.perf_counter() - t0:.2f} s (the solver is not built yet)")
    return 0
