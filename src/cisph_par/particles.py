"""The particle store: a structure of arrays, owned rows first, then ghosts.

Rows ``[0, n_owned)`` belong to this rank; rows ``[n_owned, n)`` are ghosts (copies of other
ranks' particles, or periodic images) that the halo exchange appends and refreshes. Every
field is a numpy array whose first axis runs over particles. Fields travel between ranks
packed as columns of one float64 matrix (integers below 2**53 survive exactly).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

# name -> (dtype, vector?) for the fields every scene carries; solvers may add more.
BASE_FIELDS = {
    "x": (np.float64, True), "v": (np.float64, True), "m": (np.float64, False),
    "rho": (np.float64, False), "p": (np.float64, False), "phase": (np.int8, False),
    "gid": (np.int64, False),
}


class Particles:
    """Owned + ghost particles of one rank, as named numpy arrays."""

    def __init__(self, dim: int, fields: dict, n_owned: int | None = None):
        self.dim = dim
        self.f: dict = {}
        self.kinds: dict = {}
        n = len(fields["gid"])
        for name, arr in fields.items():
            dtype, vec = BASE_FIELDS.get(name, (np.asarray(arr).dtype, np.ndim(arr) == 2))
            self.f[name] = np.ascontiguousarray(arr, dtype=dtype)
            self.kinds[name] = (dtype, vec)
            assert len(self.f[name]) == n, f"field {name} has {len(arr)} rows, expected {n}"
        for name, (dtype, vec) in BASE_FIELDS.items():
            if name not in self.f:
                self.add_field(name, dtype, vec, n)
        self.n_owned = n if n_owned is None else n_owned

    @property
    def n(self) -> int:
        return len(self.f["gid"])

    @property
    def n_ghost(self) -> int:
        return self.n - self.n_owned

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["f"][name]
        except KeyError:
            raise AttributeError(name) from None

    def add_field(self, name: str, dtype=np.float64, vector: bool = False, n: int | None = None):
        """Add a zero field (if absent) and return it."""
        n = self.n if n is None else n
        if name not in self.f:
            shape = (n, self.dim) if vector else (n,)
            self.f[name] = np.zeros(shape, dtype)
            self.kinds[name] = (dtype, vector)
        return self.f[name]

    def ncols(self, names: Iterable[str]) -> int:
        return sum(self.dim if self.kinds[k][1] else 1 for k in names)

    def pack(self, names: Iterable[str], idx: np.ndarray) -> np.ndarray:
        """Rows ``idx`` of the named fields as one float64 matrix (k, ncols)."""
        names = list(names)
        cols = [self.f[k][idx].reshape(len(idx), self.dim if self.kinds[k][1] else 1)
                .astype(np.float64) for k in names]
        if not cols:
            return np.zeros((len(idx), 0))
        if len(cols) == 1:      # a new array already (fancy indexing), and contiguous
            return np.ascontiguousarray(cols[0])
        return np.ascontiguousarray(np.hstack(cols))

    def unpack(self, names: Iterable[str], buf: np.ndarray) -> dict:
        """Inverse of :meth:`pack`: a dict of typed arrays."""
        out, c = {}, 0
        for k in names:
            dtype, vec = self.kinds[k]
            w = self.dim if vec else 1
            col = buf[:, c:c + w]
            c += w
            arr = col if vec else col[:, 0]
            if np.issubdtype(dtype, np.integer):
                arr = np.rint(arr)
            out[k] = np.ascontiguousarray(arr, dtype=dtype)
        return out

    def drop_ghosts(self) -> None:
        for k in self.f:
            self.f[k] = self.f[k][: self.n_owned]

    def keep_owned(self, mask: np.ndarray) -> None:
        """Keep only the owned rows where ``mask``; ghosts are dropped."""
        for k in self.f:
            self.f[k] = self.f[k][: self.n_owned][mask]
        self.n_owned = len(self.f["gid"])

    def append(self, data: dict, as_owned: bool) -> None:
        """Append rows (every field; missing ones zero). Owned rows go before any ghosts."""
        if as_owned and self.n_ghost:
            raise RuntimeError("append owned rows only when no ghosts are present")
        k = len(data["gid"])
        for name in self.f:
            if name in data:
                add = np.asarray(data[name], self.kinds[name][0])
            else:
                add = np.zeros((k,) + self.f[name].shape[1:], self.kinds[name][0])
            self.f[name] = np.concatenate([self.f[name], add])
        if as_owned:
            self.n_owned += k

    def sort_owned_by(self, key: np.ndarray) -> None:
        """Reorder owned rows (no ghosts present) by ``key``; keeps memory access local."""
        order = np.argsort(key, kind="stable")
        for k in self.f:
            self.f[k] = self.f[k][order]
