"""Pressure accelerations: eq. 1 (symmetric) for the gas, eq. 6 for the liquid, in one pass."""
from __future__ import annotations

import numpy as np

from .. import GAS, LIQUID, WALL
from ..pairloops import corrected_sums, pressure_sum, seen_pressures
from . import PairGeom


def pressure_accel(g: PairGeom, p: np.ndarray, rho: np.ndarray, vol: np.ndarray,
                   p_inf: float, moment: np.ndarray, jump=None, ghost=None,
                   p_seen=None, p_wall=None, vol_liq=None) -> np.ndarray:
    """Pressure acceleration of every owned particle (walls get 0), divided by the lattice
    moment ``m`` of its phase's lattice so that a uniform gradient gives the exact force
    (docs/method.md: the force per over-pressure otherwise tends to ``m`` at first order).

    Gas ``a`` (first term of eq. 1): ``-(1/rho_a) sum_b V_b (p_a + p_b) grad_a W_ab``, i.e.
    ``-sum_b m_b (p_a + p_b)/(rho_a rho_b) grad_a W_ab``: pairwise antisymmetric, so momentum
    is conserved between gas, walls and liquid.

    Liquid ``a`` (eq. 6, applied to every liquid particle):
    ``-(1/rho_a) sum_b V_b (p_b - P_inf) grad_a W_ab``. Eq. 6 adds to the symmetric sum the
    missing neighbours at ``P_inf``; a full lattice has ``sum_b V_b grad_a W_ab = 0``, so the
    ``p_a`` terms cancel and this difference form is what is left. It needs no free-surface
    detection and is exact (times ``m``) for a linear pressure.

    ``jump`` (optional, ``sigma kappa`` per particle): the Young–Laplace jump in the values each
    phase sees of the other, for the ``jump`` surface-tension model.

    ``ghost`` (optional, :class:`~.boundary.LiquidBoundary`): ghost-fluid values for the liquid.
    A gas neighbour ``b`` enters as ``p_a + (p_b - p_a)/theta_ab`` (the liquid's own field
    extrapolated through the interface value), and every liquid row (``ghost.corrected``)
    takes :func:`corrected_gradient`, its free-surface support completed by the ghost values.

    ``p_seen`` (optional, owned + ghost rows): the gas pressures the liquid sees
    (:func:`~.boundary.interface_gas_pressure`), used for the liquid's gas neighbours.

    ``p_wall`` (optional, owned + ghost rows): the walls' pressures as the liquid sees them
    (the PPE's wall unknowns, :class:`~.walls.LiquidWall`), used for the liquid's wall
    neighbours; the gas sees a wall at its own ``p`` (:class:`~.walls.WallPressure`).
    ``vol_liq`` (optional): the volumes the liquid rows count (walls ramped by their presence,
    :func:`~.walls.wall_presence`).
    """
    n = g.n_owned
    use = np.array([p_wall is not None, p_seen is not None, jump is not None, ghost is not None])
    pj = seen_pressures(g.i, g.j, g.phi, g.phj, p, p if p_wall is None else p_wall,
                        p if p_seen is None else p_seen, p if jump is None else jump,
                        g.r if ghost is None else ghost.theta, use, LIQUID, GAS, WALL)
    corrected = ghost is not None and ghost.corrected is not None and ghost.corrected.any()
    # the plain sum only where the corrected gradient does not replace it
    skip = ghost.corrected if corrected else np.zeros(n, bool)
    s = pressure_sum(g.i, g.j, g.phi, pj, p, vol, vol if vol_liq is None else vol_liq, skip,
                     p_inf, LIQUID, GAS, g.gradw, n)
    out = -s / (rho[:n] * moment)[:, None]
    if corrected:
        rows = ghost.corrected
        out[rows] = -corrected_gradient(g, p, pj, vol if vol_liq is None else vol_liq, rows,
                                        ghost, p_inf)[rows] / rho[:n][rows][:, None]
    return out


def corrected_gradient(g: PairGeom, p: np.ndarray, pj: np.ndarray, vol: np.ndarray,
                       rows: np.ndarray, ghost=None, p_inf: float = 0.0) -> np.ndarray:
    """The eq. 6 gradient with the Bonet–Lok correction, on the owned ``rows`` (0 elsewhere)::

        grad p_a = M_a^{-1} [sum_b V_b (p_b - p_a) grad_a W_ab + (P_inf - p_a) (Q/d) n_a],
        M_a = -sum_b V_b r_ab (x) grad_a W_ab + Q n_a n_a + T (I - n_a n_a),

    ``p_b`` the values ``a`` sees (``pj`` per pair: ghost-extrapolated for gas neighbours, the
    solved wall pressure for wall neighbours); the last terms (``ghost``: the gate's ramp times
    the flat half-space sums ``Q(d)``, ``T(d)`` of :func:`~.boundary.boundary_tables`) are the
    free surface's missing neighbours at their ghost values, linear through ``P_inf`` at the
    distance ``d``. Exact for a linear field on the present neighbours, whatever their order.

    Why everywhere: under gravity the pressure's gradient is ``rho g`` throughout the liquid,
    and the plain sum's error for a disordered support, ``(M_a/m - I) rho g``, is a force that
    grows with the disorder it makes: a tank at rest given a 1e-3 velocity noise went unstable
    from its floor up, at a rate that scaled as ``sqrt(g/dx)`` (docs/validation.md, section 16).
    Next to the gas the support is full but part of it is the gas's lattice, which the gas's
    compression changes; the plain sum divided by the liquid lattice's moment ``m`` there gave
    the slab a force per over-pressure that followed the gas's state (docs/validation.md, "The
    corrected gradient next to the gas")."""
    from .numerics import inv_small
    n, dim = g.n_owned, g.rij.shape[1]
    D, M = corrected_sums(g.i, g.j, rows, vol, g.gradw, g.rij, pj, p, n)
    if ghost is not None and ghost.miss_vec is not None:
        D += (p_inf - p[:n])[:, None] * ghost.miss_vec
        M += ghost.miss_mat
    out = np.zeros((n, dim))
    out[rows] = np.einsum("akl,al->ak", inv_small(M[rows]), D[rows])
    return out
