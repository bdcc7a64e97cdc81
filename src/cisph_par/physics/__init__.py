"""Physics terms, one module each; a scene switches on only what it needs.

Every term works on a :class:`PairGeom` (the per-step pair geometry over owned + ghost
particles) and returns per-owned-particle arrays. Conventions (docs/method.md): ``r_ab = r_a - r_b``,
``u_ab = u_a - u_b``, ``grad_a W_ab = W'(r) r_ab / r`` and ``F_ab = r_ab . grad_a W_ab /
(r^2 + eps^2)`` (eq. 2), which is negative.
"""
from __future__ import annotations

import weakref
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
    # what depends only on the pair list and the phases (masks, subsets' indices): kept from
    # step to step while the list is (make_geom's ``static``); and this step's subsets
    _masks: dict = field(default_factory=dict, repr=False)
    _subsets: dict = field(default_factory=dict, repr=False)

    def pairs(self, a: int | None = None, b: int | None = None) -> np.ndarray:
        """The mask of the pairs whose row is of phase ``a`` and neighbour of phase ``b``
        (None: any), made once per pair list and shared by every term that asks."""
        key = (a, b)
        if key not in self._masks:
            mask = np.ones(len(self.i), bool)
            if a is not None:
                mask &= self.phi == a
            if b is not None:
                mask &= self.phj == b
            self._masks[key] = mask
        return self._masks[key]

    def row_phase(self, n_rows: int) -> np.ndarray:
        """The phase of each of ``n_rows`` rows (owned + ghost) from the pairs' own phases,
        rows in no pair as WALL (they enter no sum); kept with the masks, as it changes only
        with the pair list."""
        from .. import WALL
        key = ("row phase", n_rows)
        if key not in self._masks:
            ph = np.full(n_rows, WALL, dtype=np.int8)
            ph[self.j] = self.phj
            ph[self.i] = self.phi
            self._masks[key] = ph
        return self._masks[key]

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Scatter-add per-pair values (n_pairs,) or (n_pairs, k) onto the owned rows."""
        from .numerics import scatter_sum
        return scatter_sum(self.i, values, self.n_owned)

    def subset(self, phase: int | None = None, mask: np.ndarray | None = None) -> "PairSubset":
        """The pairs whose row is of ``phase`` (made once per step and shared: the PPE rows,
        the ghost boundary, the interface row and the bulk band each ask), or those of an
        explicit ``mask`` (not shared)."""
        if mask is not None:
            return PairSubset(self, mask)
        if phase not in self._subsets:
            key = ("subset", phase)
            if key not in self._masks:          # the indices, kept with the pair list
                idx = np.flatnonzero(self.pairs(phase))
                self._masks[key] = (idx, self.i[idx], self.j[idx], self.phj[idx])
            sub = PairSubset(self, self._masks[key][0])
            sub.i, sub.j, sub.phj = self._masks[key][1:]
            self._subsets[phase] = sub
        return self._subsets[phase]


class PairSubset:
    """Some pairs of a :class:`PairGeom`, with their own scatter-add onto the owned rows. Why:
    a term that touches only the liquid's or the gas's rows should not pass over all pairs.
    Each pair array is gathered when first asked for."""

    _FIELDS = ("i", "j", "w", "gradw", "rij", "phj", "F", "r")

    def __init__(self, g: PairGeom, mask: np.ndarray):
        # a weak reference: the geometry keeps its subsets, and a cycle would hold every
        # step's pair arrays until the cyclic collector ran (a 3D run ran out of memory)
        self._g = weakref.ref(g)
        mask = np.asarray(mask)
        self.idx = np.flatnonzero(mask) if mask.dtype == bool else mask   # a mask or indices
        self.n = g.n_owned

    def __getattr__(self, name: str):
        if name not in PairSubset._FIELDS:
            raise AttributeError(name)
        value = getattr(self.geom, name)[self.idx]
        setattr(self, name, value)
        return value

    @property
    def geom(self) -> PairGeom:
        """The geometry these pairs are a subset of."""
        return self._g()

    def sum(self, v: np.ndarray) -> np.ndarray:
        from .numerics import scatter_sum
        return scatter_sum(self.i, v, self.n)


def make_geom(i, j, x, kernel, h: float, n_owned: int, phi=None, phj=None,
              static: dict | None = None) -> PairGeom:
    """Recompute separations and kernel values of a fixed pair list at the current positions
    (one compiled pass, :func:`~cisph_par.pairloops.geometry`). ``static`` (optional): a dict
    the caller keeps for as long as the pair list and its phases do not change, in which the
    phase masks and subsets' indices are kept from one step to the next."""
    from ..pairloops import geometry, geometry_2d
    loop = geometry_2d if x.shape[1] == 2 else geometry
    rij, r, w, gradw, F = loop(i, j, x, kernel.shape_id, kernel.sigma(h), h, (0.01 * h) ** 2)
    return PairGeom(i, j, rij, r, w, gradw, F, n_owned, phi, phj,
                    _masks={} if static is None else static)


def to_all_rows(g: PairGeom, owned: np.ndarray, exchange, who: str) -> np.ndarray:
    """Owned-row values -> owned + ghost rows through ``exchange`` (a halo refresh); without
    one, only a pair list free of ghosts may use them as they are (``who`` names the caller)."""
    if exchange is not None:
        return exchange(owned)
    if len(g.j) and int(g.j.max()) >= g.n_owned:
        raise ValueError(f"{who}: neighbours include ghost rows; pass `exchange` "
                         "(owned -> owned+ghost halo refresh)")
    return owned
