"""Smoothing kernels: Wendland C2, cubic B-spline, Morris quintic spline.

Every kernel is radial, ``W(r, h) = sigma_d / h^d * f(q)`` with ``q = r / h`` and a shape
function ``f`` that vanishes for ``q >= support``; the cut-off radius is ``rc = support * h``.
``sigma_d`` normalises the kernel in ``d`` dimensions: ``int W dV = 1``.

==============  =======  ==========================================  =======================
kernel          support  f(q)  (a_k = max(k - q, 0))                  sigma_1, sigma_2, sigma_3
==============  =======  ==========================================  =======================
wendland_c2     2        (1 - q/2)^4 (2q + 1)         (d = 2, 3)      -, 7/(4 pi), 21/(16 pi)
                         (1 - q/2)^3 (3q/2 + 1)       (d = 1)         5/8
cubic           2        a_2^3 / 4 - a_1^3                            2/3, 10/(7 pi), 1/pi
quintic         3        a_3^5 - 6 a_2^5 + 15 a_1^5   (Morris 1996)   1/120, 7/(478 pi), 1/(120 pi)
==============  =======  ==========================================  =======================

``dwdr`` is the radial derivative ``W'(r) = sigma_d / h^(d+1) * f'(q)``; it is zero at
``r = 0`` for all three kernels, so ``grad W = W'(r) r_vec / r`` is safe to take as 0 there.
"""
from __future__ import annotations

import math
from typing import Dict, Tuple, Type, Union

import numpy as np

ArrayLike = Union[float, np.ndarray]


class Kernel:
    """Base class: a radial kernel normalised in ``dim`` dimensions.

    Subclasses set ``name``, ``support`` (q_max) and ``_sigma`` (dim -> sigma_d) and
    implement the shape function ``_f(q)`` and its derivative ``_df(q)``.
    """

    name: str = ""
    support: float = 0.0
    _sigma: Dict[int, float] = {}

    def __init__(self, dim: int) -> None:
        if dim not in self._sigma:
            raise ValueError(
                f"kernel {self.name!r} has no normalisation for dim={dim}; "
                f"valid dims: {sorted(self._sigma)}")
        self.dim = int(dim)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dim={self.dim})"

    def cutoff(self, h: float) -> float:
        """Cut-off radius ``rc = support * h``."""
        return self.support * h

    def sigma(self, h: float) -> float:
        """Normalisation ``sigma_d / h^d``."""
        return self._sigma[self.dim] / h ** self.dim

    def w(self, r: ArrayLike, h: float) -> np.ndarray:
        """Kernel value ``W(r, h) = sigma_d / h^d f(r/h)``."""
        q = np.asarray(r, dtype=float) / h
        return self.sigma(h) * self._f(q)

    def dwdr(self, r: ArrayLike, h: float) -> np.ndarray:
        """Radial derivative ``W'(r) = sigma_d / h^(d+1) f'(r/h)`` (<= 0)."""
        q = np.asarray(r, dtype=float) / h
        return (self.sigma(h) / h) * self._df(q)

    def w_dwdr(self, r: ArrayLike, h: float) -> Tuple[np.ndarray, np.ndarray]:
        """Both ``W`` and ``W'`` (subclasses share the polynomial terms)."""
        return self.w(r, h), self.dwdr(r, h)

    @property
    def shape_id(self) -> int:
        """The number of this shape in the compiled pair loops (:mod:`cisph_par.pairloops`)."""
        from . import pairloops
        return getattr(pairloops, self._shape_name[self.dim > 1])

    def _f(self, q: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _df(self, q: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class WendlandC2(Kernel):
    """Wendland C2, support 2h.

    d = 2, 3: ``f = (1 - q/2)^4 (2q + 1)``, ``f' = -5 q (1 - q/2)^3``.
    d = 1:    ``f = (1 - q/2)^3 (1.5q + 1)``, ``f' = -3 q (1 - q/2)^2`` (the 1D C2 member).
    """

    name = "wendland_c2"
    support = 2.0
    _shape_name = ("WENDLAND_1D", "WENDLAND")
    _sigma = {1: 5.0 / 8.0, 2: 7.0 / (4.0 * math.pi), 3: 21.0 / (16.0 * math.pi)}

    def _f(self, q: np.ndarray) -> np.ndarray:
        t = np.maximum(1.0 - 0.5 * q, 0.0)
        if self.dim == 1:
            return t ** 3 * (1.5 * q + 1.0)
        return t ** 4 * (2.0 * q + 1.0)

    def _df(self, q: np.ndarray) -> np.ndarray:
        t = np.maximum(1.0 - 0.5 * q, 0.0)
        if self.dim == 1:
            return -3.0 * q * t * t
        return -5.0 * q * t ** 3

    def w_dwdr(self, r: ArrayLike, h: float) -> Tuple[np.ndarray, np.ndarray]:
        """``W`` and ``W'`` sharing ``t = 1 - q/2`` (the hot path of ``pair_kernel``)."""
        if self.dim == 1:
            return super().w_dwdr(r, h)
        q = np.asarray(r, dtype=float) / h
        t = np.maximum(1.0 - 0.5 * q, 0.0)
        t3 = t * t * t
        s = self.sigma(h)
        w = (s * t3) * t * (2.0 * q + 1.0)
        dw = (-5.0 * s / h) * q * t3
        return w, dw


class CubicSpline(Kernel):
    """Cubic B-spline (Monaghan & Lattanzio 1985), support 2h.

    ``f = (2 - q)_+^3 / 4 - (1 - q)_+^3`` (= 1 - 3q^2/2 + 3q^3/4 for q < 1),
    ``f' = -3/4 (2 - q)_+^2 + 3 (1 - q)_+^2``.
    """

    name = "cubic"
    support = 2.0
    _shape_name = ("CUBIC", "CUBIC")
    _sigma = {1: 2.0 / 3.0, 2: 10.0 / (7.0 * math.pi), 3: 1.0 / math.pi}

    def _f(self, q: np.ndarray) -> np.ndarray:
        a2 = np.maximum(2.0 - q, 0.0)
        a1 = np.maximum(1.0 - q, 0.0)
        return 0.25 * a2 ** 3 - a1 ** 3

    def _df(self, q: np.ndarray) -> np.ndarray:
        a2 = np.maximum(2.0 - q, 0.0)
        a1 = np.maximum(1.0 - q, 0.0)
        return -0.75 * a2 * a2 + 3.0 * a1 * a1


class QuinticSpline(Kernel):
    """Quintic spline (Morris, Fox & Zhu 1997; Morris 1996 thesis), support 3h.

    ``f = (3 - q)_+^5 - 6 (2 - q)_+^5 + 15 (1 - q)_+^5``,
    ``f' = -5 [(3 - q)_+^4 - 6 (2 - q)_+^4 + 15 (1 - q)_+^4]``.
    The 3D constant is ``1/(120 pi)`` (= 3/(360 pi)); the ``3/(359 pi)`` often quoted
    integrates to 1.0028 (checked by quadrature in tests/test_kernels.py).
    """

    name = "quintic"
    support = 3.0
    _shape_name = ("QUINTIC", "QUINTIC")
    _sigma = {1: 1.0 / 120.0, 2: 7.0 / (478.0 * math.pi), 3: 1.0 / (120.0 * math.pi)}

    def _f(self, q: np.ndarray) -> np.ndarray:
        a3 = np.maximum(3.0 - q, 0.0)
        a2 = np.maximum(2.0 - q, 0.0)
        a1 = np.maximum(1.0 - q, 0.0)
        return a3 ** 5 - 6.0 * a2 ** 5 + 15.0 * a1 ** 5

    def _df(self, q: np.ndarray) -> np.ndarray:
        a3 = np.maximum(3.0 - q, 0.0)
        a2 = np.maximum(2.0 - q, 0.0)
        a1 = np.maximum(1.0 - q, 0.0)
        return -5.0 * (a3 ** 4 - 6.0 * a2 ** 4 + 15.0 * a1 ** 4)


KERNELS: Dict[str, Type[Kernel]] = {
    WendlandC2.name: WendlandC2,
    CubicSpline.name: CubicSpline,
    QuinticSpline.name: QuinticSpline,
}


def get_kernel(name: str, dim: int) -> Kernel:
    """Kernel object by name (``"wendland_c2"``, ``"cubic"``, ``"quintic"``) for ``dim``."""
    try:
        cls = KERNELS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown kernel {name!r}; valid choices: {', '.join(sorted(KERNELS))}") from None
    return cls(dim)
