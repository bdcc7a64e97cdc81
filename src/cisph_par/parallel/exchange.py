"""Migration and halo (ghost) exchange: numpy buffers through mpi4py ``Alltoallv``.

Nothing on this path is pickled. A halo remembers what it sent (indices and periodic shifts),
so refreshing a field on the ghosts after a solve sends just that field, in the same order.
"""
from __future__ import annotations

import numpy as np

from ..particles import Particles
from .decomp import Decomposition


def _alltoallv(comm, send: np.ndarray, counts: np.ndarray, rcounts=None) -> tuple:
    """Exchange rows of a float64 matrix; ``counts[r]`` rows go to rank r (rows sorted by r).
    ``rcounts`` (optional): the rows that will come from each rank, when the caller knows them
    (a halo's refresh); otherwise exchanged first."""
    from mpi4py import MPI
    ncols = send.shape[1] if send.ndim == 2 else 1
    counts = np.asarray(counts, np.int64)
    if rcounts is None:
        rcounts = np.empty_like(counts)
        comm.Alltoall(counts, rcounts)
    sc, rc = counts * ncols, rcounts * ncols
    sd = np.concatenate([[0], np.cumsum(sc)[:-1]])
    rd = np.concatenate([[0], np.cumsum(rc)[:-1]])
    recv = np.empty((int(rcounts.sum()), ncols))
    comm.Alltoallv([np.ascontiguousarray(send), (sc, sd), MPI.DOUBLE],
                   [recv, (rc, rd), MPI.DOUBLE])
    return recv, rcounts


def migrate(parts: Particles, decomp: Decomposition, comm) -> int:
    """Send every owned particle to the rank whose box holds it; ghosts are dropped.

    Returns the number of particles that left this rank.
    """
    parts.drop_ghosts()
    decomp.wrap(parts.x)
    dest = decomp.owner(parts.x)
    dest[dest < 0] = comm.rank          # outside every box: keep it; the solver will complain
    leaving = dest != comm.rank
    n_leave = int(np.count_nonzero(leaving))
    total = comm.allreduce(n_leave)
    if total == 0:
        return 0
    idx = np.flatnonzero(leaving)
    idx = idx[np.argsort(dest[idx], kind="stable")]
    names = list(parts.f)
    buf = parts.pack(names, idx)
    counts = np.bincount(dest[idx], minlength=comm.size)
    recv, _ = _alltoallv(comm, buf, counts)
    parts.keep_owned(~leaving)
    parts.append(parts.unpack(names, recv), as_owned=True)
    return n_leave


class Halo:
    """What this rank sent as ghosts, so that fields can be refreshed cheaply."""

    def __init__(self, comm, send_idx, send_shift, send_counts, n_owned, n_ghost):
        self.comm = comm
        self.send_idx = send_idx          # owned row indices, grouped by destination rank
        self.send_shift = send_shift      # periodic shift added to the position, per row
        self.send_counts = send_counts    # rows per destination rank
        self.n_owned = n_owned
        self.n_ghost = n_ghost
        self.recv_counts = None           # rows from each rank (known once built)
        self._plans: dict = {}            # column count -> MPI counts and displacements

    def update(self, parts: Particles, names) -> None:
        """Refresh the named fields of the ghosts from their owners (same order as built)."""
        names = [k for k in names]
        buf = parts.pack(names, self.send_idx)
        if "x" in names:
            c = sum(parts.dim if parts.kinds[k][1] else 1 for k in names[: names.index("x")])
            buf[:, c:c + parts.dim] += self.send_shift
        recv = self._exchange(buf)
        c = 0
        for k in names:            # straight into the ghost rows: no typed copy in between
            dtype, vec = parts.kinds[k]
            col = recv[:, c:c + parts.dim] if vec else recv[:, c]
            c += parts.dim if vec else 1
            parts.f[k][self.n_owned:] = np.rint(col) if np.issubdtype(dtype, np.integer) \
                else col

    def _exchange(self, buf: np.ndarray) -> np.ndarray:
        """The ghosts' rows of ``buf`` (this rank's send rows) from their owners.

        A refresh comes 5-10 times a step and a gas sub-step, so its fixed cost counts at a
        few hundred particles a rank: the counts and displacements are kept per column count,
        and one rank (its ghosts are its own periodic images, in the order sent) copies nothing.
        """
        if self.comm.size == 1:
            return buf
        if self.recv_counts is None:
            recv, self.recv_counts = _alltoallv(self.comm, buf, self.send_counts)
            return recv
        from mpi4py import MPI
        ncols = buf.shape[1]
        plan = self._plans.get(ncols)
        if plan is None:
            sc, rc = self.send_counts * ncols, self.recv_counts * ncols
            plan = (sc, np.concatenate([[0], np.cumsum(sc)[:-1]]),
                    rc, np.concatenate([[0], np.cumsum(rc)[:-1]]), int(self.recv_counts.sum()))
            self._plans[ncols] = plan
        sc, sd, rc, rd, n_recv = plan
        recv = np.empty((n_recv, ncols))
        self.comm.Alltoallv([buf, (sc, sd), MPI.DOUBLE], [recv, (rc, rd), MPI.DOUBLE])
        return recv


def _box_distance(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Euclidean distance from points to a box (0 inside); infinite faces are fine."""
    d = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return np.sqrt(np.sum(d * d, axis=1))


def build_halo(parts: Particles, decomp: Decomposition, comm, rc: float,
               names=None) -> Halo:
    """Append as ghosts every particle (and periodic image) within ``rc`` of another box.

    The loop runs over destination ranks and periodic shifts (at most 8 x 27), vectorized over
    particles. Ghost positions carry the periodic shift, so neighbour search needs no wrap.
    """
    parts.drop_ghosts()
    names = list(parts.f) if names is None else list(names)
    x = parts.x
    idx_l, shift_l, counts = [], [], np.zeros(comm.size, np.int64)
    shifts = decomp.shifts()
    for r in range(comm.size):
        for s in shifts:
            if r == comm.rank and not np.any(s):
                continue
            near = np.flatnonzero(_box_distance(x + s, decomp.lo[r], decomp.hi[r]) < rc)
            idx_l.append(near)
            shift_l.append(np.broadcast_to(s, (len(near), parts.dim)))
            counts[r] += len(near)
    send_idx = np.concatenate(idx_l) if idx_l else np.zeros(0, np.int64)
    send_shift = np.concatenate(shift_l) if shift_l else np.zeros((0, parts.dim))
    halo = Halo(comm, send_idx, send_shift, counts, parts.n_owned, 0)
    buf = parts.pack(names, send_idx)
    c = sum(parts.dim if parts.kinds[k][1] else 1 for k in names[: names.index("x")])
    buf[:, c:c + parts.dim] += send_shift
    recv, halo.recv_counts = _alltoallv(comm, buf, counts)
    parts.append(parts.unpack(names, recv), as_owned=False)
    halo.n_ghost = parts.n_ghost
    return halo


def distribute(init, comm, cfg) -> tuple:
    """Split the whole initial scene (held by every rank) by RCB; keep this rank's part.

    Returns ``(Particles, Decomposition)``. Walls are decomposed with everything else.
    """
    dec = Decomposition.from_points(init.x, comm.size, cfg.domain.lower, cfg.domain.upper,
                                    cfg.domain.periodic)
    x = init.x.copy()
    dec.wrap(x)
    own = dec.owner(x)
    mine = own == comm.rank
    fields = {"x": x[mine], "v": init.v[mine], "m": init.m[mine], "rho": init.rho[mine],
              "phase": init.phase[mine], "gid": init.gid[mine]}
    fields.update({k: v[mine] for k, v in init.extra.items()})
    return Particles(cfg.scene.dim, fields), dec
