"""Physics terms, one module each; a scene switches on only what it needs.

Every term works on a :class:`PairGeom` (the per-step pair geometry over owned + ghost
particles) and returns per-owned-particle arrays. Conventions (docs/method.md): ``r_ab = r_a - r_b``,
``u_ab = u_a - u_b``, ``grad_a W_ab = W'(r) r_ab / r`` and ``F_ab = r_ab . grad_a W_ab /
(r^2 + eps^2)`` (eq. 2), which is negative.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PairGeom:
    """Pair geometry of one step: indices, separations, kernel values and gradients."""

    i: np.ndarray          # owned row of each pair
    j: np.ndarray          # neighbour row (owned or ghost)
    rij: np.ndarray        # (n_pairs, dim)
    r: np.ndarray
    w: np.ndarray          # W(r)
    gradw: np.ndarray      # grad_a W_ab, (n_pairs, dim)
    F: np.ndarray          # eq. 2
    n_owned: int
    phi: np.ndarray = None   # phase of i and of j per pair (fixed between neighbour rebuilds)
    phj: np.ndarray = None
    sub: np.ndarray = None   # the pairs' indices in the full list, when this is a subset of it
    _masks: dict = field(default_factory=dict, repr=False)

    def pairs(self, a: int | None = None, b: int | None = None) -> np.ndarray:
        """The mask of the pairs whose row is of phase ``a`` and neighbour of phase ``b``
        (None: any), made once per step and shared by every term that asks."""
        key = (a, b)
        if key not in self._masks:
            mask = np.ones(len(self.i), bool)
            if a is not None:
                mask &= self.phi == a
            if b is not None:
                mask &= self.phj == b
            self._masks[key] = mask
        return self._masks[key]

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Scatter-add per-pair values (n_pairs,) or (n_pairs, k) onto the owned rows."""
        from .numerics import scatter_sum
        return scatter_sum(self.i, values, self.n_owned)


def make_geom(i, j, x, kernel, h: float, n_owned: int, phi=None, phj=None) -> PairGeom:
    """Recompute separations and kernel values of a fixed pair list at the current positions."""
    rij = x[i] - x[j]
    r = np.sqrt(np.einsum("pk,pk->p", rij, rij))
    w, dw = kernel.w_dwdr(r, h)
    with np.errstate(invalid="ignore", divide="ignore"):
        gradw = rij * np.where(r > 0, dw / r, 0.0)[:, None]
    F = dw * r / (r * r + (0.01 * h) ** 2)
    return PairGeom(i, j, rij, r, w, gradw, F, n_owned, phi, phj)


def to_all_rows(g: PairGeom, owned: np.ndarray, exchange, who: str) -> np.ndarray:
    """Owned-row values -> owned + ghost rows through ``exchange`` (a halo refresh); without
    one, only a pair list free of ghosts may use them as they are (``who`` names the caller)."""
    if exchange is not None:
        return exchange(owned)
    if len(g.j) and int(g.j.max()) >= g.n_owned:
        raise ValueError(f"{who}: neighbours include ghost rows; pass `exchange` "
                         "(owned -> owned+ghost halo refresh)")
    return owned
