"""Particle shifting for the liquid: Fickian form of Lind, Xu, Stansby & Rogers (2012,
J. Comput. Phys. 231, 1499, "Incompressible SPH for free-surface flows: a generalised
diffusion-based algorithm for stability and validations"), after Xu, Stansby & Laurence (2009).

    grad C_a = sum_b V_b grad_a W_ab        (all neighbours: liquid, gas and wall)
    dr_a     = -D grad C_a,   D = coeff h^2

With ``grad_a W_ab = W'(r) r_ab / r`` and ``W' < 0``, ``grad_a W_ab`` points from ``a`` to
``b``, so ``grad C`` points towards the denser side and ``-D grad C`` moves ``a`` from dense to
sparse (the sign the tests pin). Gas and wall neighbours fill the support, so the first liquid
row is not pulled into the gas nor onto a wall; only owned liquid rows move.

Boundary rows (Lind et al. 2012, free-surface treatment): the component along the boundary
normal is removed, keeping the tangential part only, so shifting never moves a particle off
the free surface nor across the gas interface:

- free surface: liquid rows with ``sum_b V_b W_ab + V_a W(0) < surface_frac * sigma0``
  (truncated support); normal ``-grad C`` (towards the missing support), Shepard-smoothed
  over the neighbours (as in Lind's group's codes): the row's own ``-grad C`` is the shift's
  own direction, so removing it would leave no tangential part at all;
- gas interface: liquid rows with any gas neighbour; normal ``sum_gas V_b grad_a W_ab``
  (towards the gas). All rows within the support of the gas are taken, not just the first:
  the gas is compressed or expanded with the bubble, and its number density would otherwise
  push the liquid away from (or into) the interface rows and open a gap.

A row that is both gets both normals removed (Gram-Schmidt). The magnitude is then capped at
``max_frac * dx`` per call (Xu et al. 2009 recommend ~0.1 dx): the linearised diffusion holds
only for small moves, the fields are carried over without a Taylor correction (or with a
first-order one, ``phi' = phi + grad phi . dr``), and a near-coincident pair, whose
``|grad C|`` is large, must not jump over its neighbour.

Diffusion coefficient: ``D = coeff h^2`` (Lind et al. 2012; ~0.5 h^2 as usually quoted;
King & Lind 2021 use 0.25 h^2), not Skillen et al.'s (2013) ``D = A h |u| dt``. Our disorder
comes from the PPE noise and the oscillating interface, per step, also where ``|u|`` is
small (the far liquid, the turning points of a bubble oscillation), where ``A h |u| dt``
would vanish; the ``h^2`` form relaxes the same fraction of the disorder per call whatever
``dt`` is, and needs no global ``max |u|``. Its strength per unit time is ``~1/dt``, so at
the acoustic step call it every few steps or lower ``coeff``. Linear analysis on the lattice
(Wendland C2, ``h = 1.3 dx``): a mode is damped by ``1 - D lambda`` per call, with
``lambda h^2 <= 2.74``, so a call is stable for ``coeff < 0.73``; ``coeff = 0.5`` takes out
most of the disorder in two or three calls (``0.37`` would damp the stiffest mode exactly).
The square lattice is a fixed point but not a stable one: its shear mode at ``k = pi/dx`` has
``lambda h^2 = -0.05``, so repeated shifting turns it, slowly (~2.6% growth per call at
``coeff = 0.5``), into a staggered packing, which is stable at ``h = 1.2``-``1.3 dx``.

Parallel use: inputs on owned + ghost rows, output on owned rows; one halo refresh inside
(``grad C`` for the smoothed normal, the ``exchange`` argument). Limits: the Shepard test is
noisy (in a disordered bulk some interior rows read below ``surface_frac`` and lose a
component), and the second row under a free surface is not flagged (0.995 sigma0 on the
lattice) and is drawn closer (docs/validation.md, "Particle shifting").
"""
from __future__ import annotations

from typing import Callable, Optional, Tuple, Union

import numpy as np

from .. import GAS, LIQUID
from . import PairGeom, to_all_rows
from .model import Model
from .numerics import unit as _unit


def concentration_gradient(g: PairGeom, vol: np.ndarray,
                           select: np.ndarray | None = None) -> np.ndarray:
    """``grad C_a = sum_b V_b grad_a W_ab`` on owned rows, (n_owned, d); ``select``: pair mask."""
    coef = vol[g.j] if select is None else vol[g.j] * select
    return g.sum(coef[:, None] * g.gradw)


def shepard_sum(g: PairGeom, vol: np.ndarray, w0: float) -> np.ndarray:
    """Kernel sum ``sum_b V_b W_ab + V_a W(0)`` over all neighbours, owned rows (n_owned,)."""
    return g.sum(vol[g.j] * g.w) + w0 * vol[:g.n_owned]


def _remove(dr: np.ndarray, nhat: np.ndarray, rows: np.ndarray) -> None:
    """``dr -= (dr . nhat) nhat`` on ``rows`` (in place)."""
    dr[rows] -= np.einsum("ak,ak->a", dr[rows], nhat[rows])[:, None] * nhat[rows]


def surface_normal(g: PairGeom, vol: np.ndarray, grad_c: np.ndarray, w0: float) -> np.ndarray:
    """Shepard-smoothed free-surface normal ``-(sum_b V_b W_ab gradC_b + V_a W(0) gradC_a)``.

    ``grad_c``: :func:`concentration_gradient` on all rows (owned + ghost). Owned rows out.
    """
    n_own = g.n_owned
    sm = g.sum((vol[g.j] * g.w)[:, None] * grad_c[g.j])
    return -(sm + w0 * vol[:n_own, None] * grad_c[:n_own])


def shift_displacement(g: PairGeom, vol: np.ndarray, phase: np.ndarray, h: float, dx: float,
                       sigma0: float, w0: float, coeff: float = 0.5, max_frac: float = 0.1,
                       surface_frac: float = 0.95, smooth_normal: bool = True,
                       exchange: Optional[Callable[[np.ndarray], np.ndarray]] = None,
                       return_masks: bool = False
                       ) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Shifting displacement ``dr`` (n_owned, d) of the owned liquid rows; 0 for gas and walls.

    ``g``: pair geometry at the current positions (owned + ghost, with ``g.phj``, the phase of
    each neighbour); ``vol``, ``phase``: per particle, owned + ghost; ``h``: smoothing length;
    ``dx``: lattice spacing (the cap is ``max_frac * dx``); ``sigma0``: the full-support
    Shepard sum of the liquid lattice (``lattice_constants(...)["sigma0"]``); ``w0 = W(0, h)``.
    ``coeff``: ``D = coeff h^2``; ``surface_frac``: rows whose Shepard sum is below
    ``surface_frac * sigma0`` are free-surface rows. ``smooth_normal``: free-surface normal
    from the Shepard-smoothed ``-grad C`` (:func:`surface_normal`); it needs ``grad C`` on the
    ghost rows, through ``exchange`` (owned-row array (n_owned, d) -> owned + ghost rows, a
    halo refresh; collective: every rank calls it) unless there are no ghost neighbours.
    ``False``: the row's own ``-grad C``, which leaves nothing tangential (surface rows do not
    move). ``return_masks``: also return the free-surface and gas-interface row masks
    (n_owned,). The caller adds ``dr`` to the positions (optionally ``grad phi . dr`` to the
    fields) and rebuilds the geometry. Formula, boundary rows, defaults: module docstring.
    """
    n_own = g.n_owned
    liquid = np.asarray(phase[:n_own]) == LIQUID
    phj = g.phj if g.phj is not None else np.asarray(phase)[g.j]
    grad_c = concentration_gradient(g, vol)
    dr = -coeff * h * h * grad_c
    dr[~liquid] = 0.0
    floor = 1e-9 / h                            # |grad C| ~ 1/h at a boundary row
    # free surface: truncated support; normal towards the missing support
    surface = liquid & (shepard_sum(g, vol, w0) < surface_frac * sigma0)
    grad_all = to_all_rows(g, grad_c, exchange, "shifting") if smooth_normal else None
    n_fs = (surface_normal(g, vol, grad_all, w0) if smooth_normal
            else -grad_c)
    n_fs, ok_fs = _unit(n_fs, floor)
    surface_ok = surface & ok_fs
    _remove(dr, n_fs, surface_ok)
    # gas interface: any gas neighbour; normal towards the gas, orthogonal to n_fs if both
    is_gas = phj == GAS
    n_int = concentration_gradient(g, vol, is_gas)
    interface = liquid & (np.bincount(g.i, weights=is_gas.astype(float), minlength=n_own) > 0)
    rel = np.where(surface_ok, 1e-6 * np.sqrt(np.einsum("ak,ak->a", n_int, n_int)), 0.0)
    both = interface & surface_ok
    n_int[both] -= np.einsum("ak,ak->a", n_int[both], n_fs[both])[:, None] * n_fs[both]
    n_int, ok_int = _unit(n_int, np.maximum(rel, floor))
    _remove(dr, n_int, interface & ok_int)
    # cap |dr| at max_frac * dx
    mag = np.sqrt(np.einsum("ak,ak->a", dr, dr))
    big = mag > max_frac * dx
    dr[big] *= (max_frac * dx / mag[big])[:, None]
    return (dr, surface, interface) if return_masks else dr


__all__ = ["concentration_gradient", "shepard_sum", "surface_normal", "shift_displacement",
           "Shifting"]


class Shifting(Model):
    """Particle shifting of the liquid (``[shifting]``: :func:`shift_displacement`), every
    ``interval`` steps, from the step's geometry at ``x^n``; never while the gas settles."""

    name = "shifting"

    def __init__(self, cfg_shift) -> None:
        self.coeff, self.interval, self.max_frac = (cfg_shift.coeff, cfg_shift.interval,
                                                    cfg_shift.max_frac)

    def after(self, sim, st) -> None:
        import time
        if sim.settling or sim.step_no % self.interval != 0:
            return
        t0 = time.perf_counter()
        n = sim.parts.n_owned
        # a diffusion of the liquid's disorder, tangential at the boundaries
        sim.parts.x[:n] += shift_displacement(
            st.g, st.vol, sim.parts.phase, sim.h, sim.dx, sim.lc_liq["sigma0"], sim.w0,
            coeff=self.coeff, max_frac=self.max_frac, exchange=sim.exchange)
        sim.timers["shifting"] += time.perf_counter() - t0
