"""Recursive coordinate bisection on particle counts.

Each rank owns one axis-aligned box; all ranks know all boxes, so "who owns x" and "who needs
a ghost of x" are box tests. Boxes tile space: along a non-periodic axis the outer faces reach
to infinity (a particle that drifts past the domain still has an owner; the solver decides if
that is an error), along a periodic axis they stop at the domain's faces. Boxes are half-open
``[lo, hi)``, so a point on a cut belongs to exactly one rank.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rcb(x: np.ndarray, nparts: int, lower, upper) -> tuple:
    """Split the box [lower, upper) into ``nparts`` boxes holding near-equal counts of ``x``.

    The cut runs across the box's longest side at the position that puts
    ``round(n * p_left / p)`` points on the left, midway between the neighbouring coordinates.
    Returns ``(lo, hi)`` arrays of shape (nparts, dim). Deterministic: the same ``x`` gives the
    same boxes on every rank.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    lo = np.empty((nparts, len(lower)))
    hi = np.empty_like(lo)
    _split(np.asarray(x, float), 0, nparts, lower.copy(), upper.copy(), lo, hi)
    return lo, hi


def _split(x, first, p, lower, upper, lo, hi):
    if p == 1:
        lo[first], hi[first] = lower, upper
        return
    p_left = p // 2
    ext = upper - lower
    span = np.where(np.isfinite(ext), ext, np.ptp(x, axis=0) if len(x) else 0.0)
    axis = int(np.argmax(span))
    k = int(round(len(x) * p_left / p))
    if len(x) == 0:
        cut = 0.5 * (lower[axis] + upper[axis]) if np.isfinite(ext[axis]) else 0.0
    else:
        c = np.sort(x[:, axis])
        cut = c[0] - 1.0 if k == 0 else (c[-1] + 1.0 if k >= len(c) else 0.5 * (c[k - 1] + c[k]))
    left = x[:, axis] < cut
    up_l, lo_r = upper.copy(), lower.copy()
    up_l[axis] = lo_r[axis] = cut
    _split(x[left], first, p_left, lower, up_l, lo, hi)
    _split(x[~left], first + p_left, p - p_left, lo_r, upper, lo, hi)


@dataclass
class Decomposition:
    """The boxes of all ranks, the domain and its periodic axes."""

    lo: np.ndarray            # (nranks, dim)
    hi: np.ndarray
    lower: np.ndarray         # domain
    upper: np.ndarray
    periodic: np.ndarray      # (dim,) bool

    @classmethod
    def from_points(cls, x_all: np.ndarray, nranks: int, lower, upper, periodic):
        """RCB of the full point set (the same on all ranks); outer non-periodic faces open."""
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        per = np.asarray(periodic, bool)
        big_lo = np.where(per, lower, -np.inf)
        big_hi = np.where(per, upper, np.inf)
        lo, hi = rcb(x_all, nranks, big_lo, big_hi)
        return cls(lo, hi, lower, upper, per)

    @property
    def length(self) -> np.ndarray:
        return self.upper - self.lower

    def owner(self, x: np.ndarray) -> np.ndarray:
        """Rank owning each point (points must already be wrapped into periodic range)."""
        own = np.full(len(x), -1, np.int64)
        for r in range(len(self.lo)):   # loop over ranks, vectorized over points
            m = np.all((x >= self.lo[r]) & (x < self.hi[r]), axis=1)
            own[m & (own < 0)] = r
        return own

    def wrap(self, x: np.ndarray) -> None:
        """Wrap positions into the domain along periodic axes, in place."""
        for d in np.flatnonzero(self.periodic):
            x[:, d] = self.lower[d] + np.mod(x[:, d] - self.lower[d], self.length[d])
            # mod can return exactly L for tiny negative inputs
            x[x[:, d] >= self.upper[d], d] = self.lower[d]

    def shifts(self) -> np.ndarray:
        """All periodic image shifts (k, dim), the zero shift first."""
        dim = len(self.lower)
        opts = [(0.0, -self.length[d], self.length[d]) if self.periodic[d] else (0.0,)
                for d in range(dim)]
        grid = np.stack(np.meshgrid(*opts, indexing="ij"), -1).reshape(-1, dim)
        return grid
