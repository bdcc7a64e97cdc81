"""Will the run fit? An estimate of a scene's particles and memory, checked before anything
is built, so that a spacing too fine for the machine is one line (exit 2), not the kernel's
out-of-memory killer an hour into the set-up.

The memory per particle is the slope of the peak resident size against the particle count
measured on the shipped step (the pair lists dominate; docs/faults.md gives the numbers), with
a margin; the fixed cost per rank covers the interpreter, numpy, MPI and PETSc.
"""
from __future__ import annotations

import math
import socket

from .config import Config, shape_bounds
from .errors import InputError

BYTES_PER_PARTICLE = {2: 5.6e3, 3: 35e3}   # measured 3.9-4.9 and 30 kB peak, 15% margin
BYTES_PER_RANK = 2.5e8


def shape_measure(shape, dim: int) -> float:
    """Area (2D) or volume (3D) of a region's shape; a polygon's bounding box (a bound)."""
    t = shape.type
    if t in ("circle", "sphere"):
        return (math.pi * shape.radius ** 2 if dim == 2
                else 4.0 / 3.0 * math.pi * shape.radius ** 3)
    if t in ("annulus", "shell"):
        ro, ri = shape.r_outer, shape.r_inner
        return (math.pi * (ro ** 2 - ri ** 2) if dim == 2
                else 4.0 / 3.0 * math.pi * (ro ** 3 - ri ** 3))
    lo, up = shape_bounds(shape, dim)
    return math.prod(u - l for l, u in zip(lo, up))


def estimated_particles(cfg: Config) -> float:
    """About how many particles the scene's regions and walls make at ``scene.dx``."""
    dim, dx = cfg.scene.dim, cfg.scene.dx
    return sum(shape_measure(item.shape, dim) / dx ** dim for item in cfg.regions + cfg.walls)


def _available_bytes() -> float:
    """This host's available memory (``MemAvailable``), inf where the system cannot tell."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return math.inf


def check_memory(cfg: Config, comm) -> None:
    """Collective: InputError on every rank if the scene needs more memory than the hosts
    of the job have available (each host counted once, whatever its number of ranks)."""
    hosts = dict(comm.allgather((socket.gethostname(), _available_bytes())))
    avail = sum(hosts.values())
    n = estimated_particles(cfg)
    need = n * BYTES_PER_PARTICLE[cfg.scene.dim] + comm.size * BYTES_PER_RANK
    if need > avail:
        raise InputError(f"scene.dx: {cfg.scene.dx:g} makes about {n:.3g} particles, which need "
                         f"about {need / 1e9:.3g} GB of memory; the job's "
                         f"{'host has' if len(hosts) == 1 else f'{len(hosts)} hosts have'} "
                         f"{avail / 1e9:.3g} GB available (use a larger dx or more hosts)")
