"""Rayleigh–Plesset references for a gas bubble in an incompressible liquid (paper, sec. 3.1).

Four models, all with an isothermal gas ``P_B = P_B0 (R0/R)^d`` (``d`` = 1, 2, 3):

* ``rp_planar``          eq. 16, ``R'' = (P_B - P_inf) / (rho_L H)``, slab thickness ``H = R_inf0 - R0``
  constant (the free surface moves with the slab); optionally under gravity (below).
* ``rp_circular``        eq. 15 with surface tension ``S/R`` (2D Young–Laplace); the outer radius
  follows liquid-area conservation ``R_inf^2 = R_inf0^2 - R0^2 + R^2`` (docs/method.md).
* ``rp_spherical``       eq. 7, unbounded liquid, viscosity ``4 nu R'/R`` and tension ``2S/R``.
* ``rp_spherical_shell`` eq. 8, a liquid shell ``R < r < R_inf``, ``R_inf^3 = R_inf0^3 - R0^3 + R^3``.

Beyond the paper: the circular and shell equations carry the liquid viscosity as well. For a
radial potential flow the viscous stress is divergence-free in the bulk and enters only through
the normal-stress balance on the two surfaces, ``2 mu du/dr`` (the SPH liquid may be
given a small ``nu``); with ``nu_L = 0`` the printed equations are recovered exactly. Surface
tension acts on the bubble interface only, as in the paper (the free surface is where the SPH
imposes ``P_inf``).

Beyond the paper: the planar model under gravity ``g`` (magnitude, pointing to -y, onto the
floor). The slab obeys ``rho_L H R'' = P_top(R) - P_inf(t) - rho_L H g``, and the gas column
``0 <= y <= R`` below it is isothermal and in hydrostatic balance at every instant (its sound
crossing time ``R/c`` is tiny against the slab's period): ``p(y) = P_top exp(a (R - y))``,
``a = g/c^2``, with a fixed mass per unit width ``M_g``. See :func:`gas_top_pressure`.

The paper integrates with classical RK4 (``method="rk4"``); ``method="adaptive"`` is scipy's
DOP853 with tight tolerances, the independent check used by the tests.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Optional

import numpy as np

from .errors import InputError
from .physics.ambient import AmbientPressure, ambient_from_config  # noqa: F401 (re-exported)

MODELS = ("rp_planar", "rp_circular", "rp_spherical", "rp_spherical_shell")
# Isothermal exponent: P_B V = const with V ~ R^d.
_DIM = {"rp_planar": 1, "rp_circular": 2, "rp_spherical": 3, "rp_spherical_shell": 3}


@dataclass(frozen=True)
class RPProblem:
    """One Rayleigh–Plesset problem. ``R_init`` (default ``R0``) perturbs the start; ``P_B``
    always refers to ``R0``: ``P_B = P_B0 (R0/R)^d``.

    ``g`` (planar only) is the magnitude of gravity along -y and ``c2`` the gas's ``c^2``
    (``inf``: a weightless gas); with ``g > 0``, ``P_B0`` is the pressure at the gas's *top*
    at ``R0`` (the scene's ``rho c^2``: ``[phase.gas] rho`` is the density there), and the
    equilibrium is ``P_B0 = P_inf(0) + rho_L H g``."""

    model: str
    R0: float
    R_inf0: Optional[float]
    P_B0: float
    rho_L: float
    p_inf: AmbientPressure
    S: float = 0.0
    nu_L: float = 0.0
    dRdt0: float = 0.0
    R_init: Optional[float] = None
    g: float = 0.0
    c2: float = math.inf

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise InputError(f"reference.model: unknown model {self.model!r} (one of {', '.join(MODELS)})")
        if not (self.R0 > 0.0 and self.rho_L > 0.0 and self.P_B0 > 0.0):
            raise InputError("reference: R0, rho_L and P_B0 must be positive")
        if self.model != "rp_spherical" and (self.R_inf0 is None or not self.R_inf0 > self.R0):
            raise InputError(f"reference.R_inf: {self.model} needs R_inf > R0 (got {self.R_inf0})")
        if not (self.g >= 0.0 and math.isfinite(self.g) and self.c2 > 0.0):
            raise InputError(f"reference: gravity g must be finite and >= 0, c^2 > 0 (got {self.g}, {self.c2})")
        if self.g != 0.0 and self.model != "rp_planar":
            raise InputError(f"physics.gravity: the {self.model} reference does not carry gravity")

    @property
    def dim(self) -> int:
        """Isothermal exponent d (planar 1, circular 2, spherical 3)."""
        return _DIM[self.model]

    @property
    def r_start(self) -> float:
        """Initial radius: ``R_init`` if given, else ``R0``."""
        return self.R0 if self.R_init is None else float(self.R_init)

    @property
    def a(self) -> float:
        """The gas column's inverse scale height ``a = g / c^2`` (0 without gravity)."""
        return self.g / self.c2


@dataclass
class RPSolution:
    """Samples of one RP solution; ``dense`` is the adaptive integrator's interpolant (or None)."""

    t: np.ndarray
    R: np.ndarray
    dRdt: np.ndarray
    P_B: np.ndarray
    P_inf: np.ndarray
    method: str = "rk4"
    dense: Optional[Callable[[Any], np.ndarray]] = field(default=None, repr=False)

    def columns(self) -> dict[str, np.ndarray]:
        """The CSV columns, in the order of the series contract (t, R, P_B, P_inf), then dRdt."""
        return {"t": self.t, "R": self.R, "P_B": self.P_B, "P_inf": self.P_inf, "dRdt": self.dRdt}


def bubble_pressure(problem: RPProblem, R: Any) -> Any:
    """Isothermal gas, ``P_B = P_B0 (R0/R)^d``.

    Planar under gravity: the gas's *mean* pressure over its column, ``M_g c^2 / R =
    P_B0 expm1(a R0) / (a R)`` (:func:`gas_column_mass`), because that is what the run's ``P_B``
    measures (the mean of the gas particles' pressures, ``diagnostics._bubble``). It tends to
    ``P_B0 R0/R`` as ``a -> 0``."""
    R = np.asarray(R, dtype=float)
    a = problem.a
    if a == 0.0:
        return problem.P_B0 * (problem.R0 / R) ** problem.dim
    return problem.P_B0 * math.expm1(a * problem.R0) / (a * R)


def gas_column_mass(problem: RPProblem) -> float:
    """Planar gas mass per unit width, fixed by the start: ``P_top(R0) = P_B0`` in
    ``p(y) = P_top exp(a (R - y))`` gives ``M_g = int_0^R0 p/c^2 dy = P_B0 (exp(g R0/c^2) - 1)/g``
    (``P_B0 R0 / c^2`` without gravity; 0 for a weightless gas, ``c2 = inf``)."""
    a, R0 = problem.a, problem.R0
    return problem.P_B0 / problem.c2 * (math.expm1(a * R0) / a if a else R0)


def gas_top_pressure(problem: RPProblem, R: Any) -> Any:
    """Pressure at the top of the planar gas column (what the slab feels), for a column of
    fixed mass ``M_g`` in hydrostatic balance: ``int_0^R P_top exp(a (R - y)) / c^2 dy = M_g``
    gives ``P_top(R) = M_g g / (exp(g R/c^2) - 1) = P_B0 expm1(a R0) / expm1(a R)``, which
    tends to the isothermal ``P_B0 R0/R`` (eq. 16) as ``g -> 0``. Why hydrostatic at every
    instant: the gas's sound crossing time ``R/c`` (0.56 in planar_rp_gravity_1000) is tiny
    against the slab's period (125); its inertia is neglected, as in eq. 16."""
    R = np.asarray(R, dtype=float)
    a = problem.a
    if a == 0.0:
        return problem.P_B0 * problem.R0 / R
    return problem.P_B0 * math.expm1(a * problem.R0) / np.expm1(a * R)


def gas_column_pressure(problem: RPProblem, R: float, y: Any) -> Any:
    """The hydrostatic planar gas column ``p(y) = P_top(R) exp(g (R - y)/c^2)``, ``0 <= y <= R``."""
    return gas_top_pressure(problem, R) * np.exp(problem.a * (R - np.asarray(y, dtype=float)))


def _acceleration(problem: RPProblem, pinf: Optional[Callable[[float], float]] = None
                  ) -> Callable[[float, float, float], float]:
    """``R''(t, R, R')`` for the problem's model, as a scalar closure (the RK4 hot path).
    ``pinf`` (default the problem's ``P_inf``) is the forcing it reads: one smooth piece of it
    (:meth:`AmbientPressure.segments`), or a constant level."""
    m, R0 = problem.model, problem.R0
    pb0, rho, S, nu = problem.P_B0, problem.rho_L, problem.S, problem.nu_L
    pinf = problem.p_inf.scalar if pinf is None else pinf
    if m == "rp_planar":
        H = problem.R_inf0 - R0  # slab thickness, constant (eq. 16)
        # Under gravity rho_L H R'' = P_top(R) - P_inf - w, w = rho_L H g the slab's weight.
        a, w = problem.a, rho * H * problem.g
        if a == 0.0 and w == 0.0:
            def acc(t: float, R: float, V: float) -> float:
                return (pb0 * R0 / R - pinf(t)) / (rho * H)
        elif a == 0.0:
            def acc(t: float, R: float, V: float) -> float:
                return (pb0 * R0 / R - pinf(t) - w) / (rho * H)
        else:
            top = pb0 * math.expm1(a * R0)  # P_top(R) = top / expm1(a R)

            def acc(t: float, R: float, V: float) -> float:
                return (top / math.expm1(a * R) - pinf(t) - w) / (rho * H)
    elif m == "rp_circular":
        c2 = problem.R_inf0 ** 2 - R0 ** 2  # liquid area / pi

        def acc(t: float, R: float, V: float) -> float:
            ri2 = c2 + R * R
            lg = 0.5 * math.log(ri2 / (R * R))  # ln(R_inf/R)
            # Normal stress on both surfaces: 2 mu du/dr with u = R R'/r.
            visc = 2.0 * nu * V * (1.0 / R - R / ri2)
            num = ((pb0 * (R0 / R) ** 2 - pinf(t)) / rho - S / (rho * R) - visc
                   - (R * R / ri2 - 1.0) * 0.5 * V * V - V * V * lg)
            return num / (R * lg)
    elif m == "rp_spherical":
        def acc(t: float, R: float, V: float) -> float:
            num = (pb0 * (R0 / R) ** 3 - pinf(t)) / rho - 4.0 * nu * V / R - 2.0 * S / (rho * R)
            return (num - 1.5 * V * V) / R
    else:
        c3 = problem.R_inf0 ** 3 - R0 ** 3  # liquid volume * 3/(4 pi)

        def acc(t: float, R: float, V: float) -> float:
            ri = (c3 + R ** 3) ** (1.0 / 3.0)
            # Normal stress 2 mu du/dr with u = R^2 R'/r^2 at r = R and r = R_inf.
            visc = 4.0 * nu * V * (1.0 / R - R * R / ri ** 3)
            num = ((pb0 * (R0 / R) ** 3 - pinf(t)) / rho - 2.0 * S / (rho * R) - visc
                   - ((R / ri) ** 4 - 1.0) * 0.5 * V * V)
            return (num * ri / (ri - R) - 2.0 * V * V) / R
    return acc


def _default_dt(problem: RPProblem) -> float:
    """A step resolving by 2000 steps the natural period about ``R0``, the forcing period, and
    for a step of the ambient the local period at the collapse's (or expansion's) turning
    radius (:func:`step_period`), so that the reference's own error is negligible against any
    run's (docs/validation.md, "How the numbers were measured"). Why the turning radius: a
    step to ``2 p0`` takes the bubble far from ``R0``, where the stiffer gas oscillates
    faster than the linear period about ``R0`` says."""
    periods = [1.0 / natural_frequency(problem, damped=False)]
    if problem.p_inf.frequency is not None:
        periods.append(problem.p_inf.period)
    if problem.p_inf.is_step:
        T = step_period(problem)
        if T is not None:
            periods.append(T)
    return min(periods) / 2000.0


def _static(problem: RPProblem, p: float) -> Callable[[float], float]:
    """``R''`` at rest, ``R -> R''(R, 0)``, under the constant ambient ``p``."""
    acc = _acceleration(problem, lambda t: p)
    return lambda R: acc(0.0, R, 0.0)


def _bracket(f: Callable[[float], float], r: float, sign: float) -> Optional[float]:
    """A radius from ``r`` on, moving by factors of 2 in the direction ``sign`` (+1 outward),
    where ``f`` has changed sign against ``f(r)``; None within 60 doublings (or a non-finite
    value: an outward search on a planar slab never turns)."""
    f0 = f(r)
    for _ in range(60):
        r = r * 2.0 ** sign
        v = f(r)
        if not math.isfinite(v):
            return None
        if (v > 0.0) != (f0 > 0.0):
            return r
    return None


def equilibrium_radius(problem: RPProblem, p: float) -> Optional[float]:
    """The bubble's radius at rest under the constant ambient ``p``: the root of
    ``R''(R, R' = 0) = 0`` (``P_B(R) = p + (d-1) S/R``, ``P_B0 (R0/R)^d`` isothermal; planar
    under gravity ``P_top(R) = p + rho_L H g``), bracketed from ``R0`` by factors of 2 and
    solved by Brent's method; None if there is none (surface tension beating the gas)."""
    from scipy.optimize import brentq

    f = _static(problem, p)
    if f(problem.R0) == 0.0:
        return problem.R0
    other = _bracket(f, problem.R0, 1.0 if f(problem.R0) > 0.0 else -1.0)
    if other is None:
        return None
    return brentq(f, min(problem.R0, other), max(problem.R0, other), xtol=1e-14 * problem.R0)


def turning_radius(problem: RPProblem, p: float) -> Optional[float]:
    """Where the bubble started at ``(r_start, dRdt0)`` first comes to rest under the constant
    ambient ``p``, the liquid inviscid: ``E(R, 0) = E(r_start, dRdt0)`` (:func:`energy` at the
    level ``p``) beyond the equilibrium :func:`equilibrium_radius`, where the potential ``E(R, 0)``
    has its minimum. Viscosity only shortens the excursion, so this is its bound. None under
    gravity (no energy there) or without an equilibrium."""
    from scipy.optimize import brentq

    if problem.g != 0.0:
        return None
    Re = equilibrium_radius(problem, p)
    if Re is None or Re == problem.r_start:
        return Re
    level = replace(problem, p_inf=AmbientPressure(p), nu_L=0.0)
    e0 = float(energy(level, problem.r_start, problem.dRdt0))

    def f(R: float) -> float:
        return float(energy(level, R, 0.0)) - e0

    other = _bracket(f, Re, 1.0 if Re > problem.r_start else -1.0)
    if other is None:
        return None
    return brentq(f, min(Re, other), max(Re, other), xtol=1e-14 * problem.R0)


def step_period(problem: RPProblem) -> Optional[float]:
    """For a step of the ambient: the local period ``2 pi / sqrt(-dR''/dR)`` at rest at the
    turning radius under the new level (:func:`turning_radius`), the shortest time scale of the
    excursion (the gas is stiffest there on a collapse; on an expansion it is at ``R0``, the
    natural period's), the derivative by central differences. None if it cannot be found."""
    p1 = problem.p_inf.levels[-1]
    R = turning_radius(problem, p1)
    if R is None:
        R = equilibrium_radius(problem, p1)
    if R is None:
        return None
    f, d = _static(problem, p1), 1e-6 * R
    w2 = -(f(R + d) - f(R - d)) / (2.0 * d)
    return 2.0 * math.pi / math.sqrt(w2) if w2 > 0.0 else None


def _rk4(problem: RPProblem, t_end: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classical RK4 on ``y = (R, R')`` over each smooth piece ``[a, b]`` of the forcing
    (:meth:`AmbientPressure.segments`), ``n = ceil((b - a)/dt)`` equal steps ending on ``b``:
    a step of the ambient falls on a grid point, never inside an RK4 step, so the fourth
    order holds across it."""
    ts, Rs, Vs = [np.zeros(1)], [np.array([problem.r_start])], [np.array([float(problem.dRdt0)])]
    for a, b, pinf in problem.p_inf.segments(t_end):
        t, R, V = _rk4_piece(_acceleration(problem, pinf), a, b, Rs[-1][-1], Vs[-1][-1], dt)
        ts.append(t[1:])
        Rs.append(R[1:])
        Vs.append(V[1:])
    return np.concatenate(ts), np.concatenate(Rs), np.concatenate(Vs)


def _rk4_piece(acc: Callable[[float, float, float], float], t0: float, t1: float, r: float,
               v: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RK4 from ``(t0, r, v)`` to ``t1`` in equal steps of at most ``dt``."""
    n = max(1, int(math.ceil((t1 - t0) / dt - 1e-9)))
    h = (t1 - t0) / n
    R = np.empty(n + 1)
    V = np.empty(n + 1)
    R[0], V[0] = r, v
    for i in range(n):
        t = t0 + i * h
        k1r, k1v = v, acc(t, r, v)
        k2r, k2v = v + 0.5 * h * k1v, acc(t + 0.5 * h, r + 0.5 * h * k1r, v + 0.5 * h * k1v)
        k3r, k3v = v + 0.5 * h * k2v, acc(t + 0.5 * h, r + 0.5 * h * k2r, v + 0.5 * h * k2v)
        k4r, k4v = v + h * k3v, acc(t + h, r + h * k3r, v + h * k3v)
        r += h / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        if not (r > 0.0 and math.isfinite(v)):
            raise ValueError(f"RP solution collapsed (R = {r:g}) at t = {t + h:g}")
        R[i + 1], V[i + 1] = r, v
    return np.linspace(t0, t1, n + 1), R, V


def _grid(problem: RPProblem, t_end: float, dt: float) -> np.ndarray:
    """The sample times of :func:`_rk4`: each piece of the forcing in equal steps."""
    ts = [np.zeros(1)]
    for a, b, _ in problem.p_inf.segments(t_end):
        n = max(1, int(math.ceil((b - a) / dt - 1e-9)))
        ts.append(np.linspace(a, b, n + 1)[1:])
    return np.concatenate(ts)


def _adaptive(problem: RPProblem, t_end: float, t_eval: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
    """DOP853 with rtol 1e-12 and absolute tolerances scaled by R0 and R0*omega, over each
    smooth piece of the forcing in turn (a step restarts the integrator, never inside a step
    of it); the dense output of the piece holding ``t``."""
    from scipy.integrate import solve_ivp

    omega = 2.0 * math.pi * natural_frequency(problem, damped=False)
    atol = [1e-14 * problem.R0, 1e-14 * problem.R0 * omega]
    y0, pieces = [problem.r_start, float(problem.dRdt0)], []
    for a, b, pinf in problem.p_inf.segments(t_end):
        acc = _acceleration(problem, pinf)
        sol = solve_ivp(lambda t, y: (y[1], acc(t, y[0], y[1])), (a, b), y0, method="DOP853",
                        rtol=1e-12, atol=atol, dense_output=True)
        if not sol.success:
            raise ValueError(f"adaptive RP integration failed: {sol.message}")
        pieces.append((b, sol.sol))
        y0 = list(sol.y[:, -1])
    ends = np.array([b for b, _ in pieces])

    def dense(t: Any) -> np.ndarray:
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.minimum(np.searchsorted(ends, tt), len(pieces) - 1)
        out = np.empty((2, tt.size))
        for i in np.unique(k):
            out[:, k == i] = pieces[i][1](tt[k == i])
        return out[:, 0] if np.ndim(t) == 0 else out

    y = dense(t_eval)
    return y[0], y[1], dense


def solve(problem: RPProblem, t_end: float, dt: Optional[float] = None, method: str = "rk4") -> RPSolution:
    """Integrate the problem's RP equation on ``[0, t_end]``.

    ``method="rk4"``: classical fourth-order Runge–Kutta (as in the paper, sec. 3.1) at the step
    ``dt`` (adjusted down so that the last step lands on ``t_end``). ``method="adaptive"``: DOP853,
    rtol 1e-12, sampled from its dense output on the same grid. A step of the ambient cuts
    ``[0, t_end]`` in two, each piece integrated on its own grid (the step time a sample).
    """
    if not t_end > 0.0:
        raise ValueError(f"t_end must be positive (got {t_end})")
    dt = _default_dt(problem) if dt is None else float(dt)
    if method == "rk4":
        t, R, V = _rk4(problem, t_end, dt)
        dense = None
    elif method == "adaptive":
        t = _grid(problem, t_end, dt)
        R, V, dense = _adaptive(problem, t_end, t)
    else:
        raise ValueError(f"unknown method {method!r} (rk4 or adaptive)")
    return RPSolution(t=t, R=R, dRdt=V, P_B=bubble_pressure(problem, R), P_inf=problem.p_inf(t),
                      method=method, dense=dense)


def _linear_coefficients(problem: RPProblem) -> tuple[float, float]:
    """``(omega0^2, 2 beta)`` of the linearisation ``x'' + 2 beta x' + omega0^2 x = 0`` about R0."""
    m, R0, pb0, rho, S, nu = problem.model, problem.R0, problem.P_B0, problem.rho_L, problem.S, problem.nu_L
    if m == "rp_planar":
        H, a = problem.R_inf0 - R0, problem.a
        if a == 0.0:
            return pb0 / (rho * H * R0), 0.0                               # eq. 20
        # -dP_top/dR at R0 = P_B0 a exp(a R0) / expm1(a R0); the weight is constant.
        return pb0 * a * math.exp(a * R0) / (math.expm1(a * R0) * rho * H), 0.0
    if m == "rp_circular":
        lg = math.log(problem.R_inf0 / R0)
        w2 = (2.0 * pb0 - S / R0) / (rho * R0 ** 2 * lg)                   # eq. 25 with S, ln(R_inf0/R0)
        return w2, 2.0 * nu * (1.0 / R0 - R0 / problem.R_inf0 ** 2) / (R0 * lg)
    w2 = (3.0 * pb0 - 2.0 * S / R0) / (rho * R0 ** 2)                      # Minnaert with tension
    damp = 4.0 * nu / R0 ** 2
    if m == "rp_spherical_shell":
        g = problem.R_inf0 / (problem.R_inf0 - R0)
        w2 *= g
        damp = 4.0 * nu * (1.0 / R0 - R0 ** 2 / problem.R_inf0 ** 3) * g / R0
    return w2, damp


def natural_frequency(problem: RPProblem, damped: bool = True) -> float:
    """Linear natural frequency ``f = omega/(2 pi)`` in Hz about ``R0`` at ``P_inf(0)``.

    * planar (eq. 21):     ``omega^2 = P_B0 / (rho_L H R0)``; under gravity
      ``omega^2 = -(dP_top/dR)(R0) / (rho_L H) = P_B0 a e^(a R0) / (rho_L H (e^(a R0) - 1))``,
      ``a = g/c^2`` (:func:`gas_top_pressure`), which tends to eq. 21 as ``a -> 0``
    * circular (eq. 15 linearised; eq. 26 inverts the log and drops S):
      ``omega^2 = (2 P_B0 - S/R0) / (rho_L R0^2 ln(R_inf0/R0))``
    * spherical (Minnaert with tension): ``omega^2 = (3 P_B0 - 2S/R0) / (rho_L R0^2)``
    * spherical shell (eq. 8 linearised): the spherical value times ``R_inf0 / (R_inf0 - R0)``

    With viscosity, ``damped=True`` returns the observed frequency ``sqrt(omega0^2 - beta^2)``
    of ``x'' + 2 beta x' + omega0^2 x = 0`` (``2 beta = 4 nu / R0^2`` for eq. 7).
    The equilibrium assumed is ``P_B0 = P_inf(0) + (d-1) S / R0`` (planar under gravity
    ``P_B0 = P_inf(0) + rho_L H g``).
    """
    w2, two_beta = _linear_coefficients(problem)
    if damped:
        w2 -= 0.25 * two_beta ** 2
    if not w2 > 0.0:
        raise ValueError(f"{problem.model}: no oscillation (omega^2 = {w2:g})")
    return math.sqrt(w2) / (2.0 * math.pi)


def planar_gas_inertia_frequency(R0: float, H: float, rho_L: float, rho_g: float, c: float) -> float:
    """Planar bubble with gas inertia (not in the paper; docs/method.md, "The references, and
    the paper's slips"): smallest root of ``x tan x = mu``.

    The gas column ``0 < y < R0`` (wall at 0) carries a linear acoustic standing wave
    ``p' = A cos(k y)``; the slab obeys ``rho_L H X'' = p'(R0)``. Then ``x = omega R0 / c`` solves
    ``x tan x = mu``, ``mu = rho_g R0 / (rho_L H)``; as ``mu -> 0``, ``x^2 -> mu`` and
    ``omega^2 -> rho_g c^2 / (rho_L H R0)``, eq. 21. Returns ``f = omega/(2 pi)`` in Hz.
    """
    from scipy.optimize import brentq

    mu = rho_g * R0 / (rho_L * H)
    if not (mu > 0.0 and c > 0.0):
        raise ValueError("planar_gas_inertia_frequency: need positive densities, lengths and c")
    # x sin x - mu cos x: -mu at 0, pi/2 at pi/2, increasing: one root, no tan() poles.
    x = brentq(lambda x: x * math.sin(x) - mu * math.cos(x), 0.0, 0.5 * math.pi, xtol=1e-300, rtol=1e-15)
    return x * c / R0 / (2.0 * math.pi)


def energy(problem: RPProblem, R: Any, dRdt: Any) -> Any:
    """Mechanical energy, conserved when ``P_inf = p0`` is constant and ``nu_L = 0``.

    With ``V = R^d`` up to a factor (isothermal work ``-P_B0 V0 ln(V/V0)``):

    * planar, per unit width:  ``E = rho_L H R'^2 / 2 - P_B0 R0 ln(R/R0) + p0 (R - R0)``
    * circular, per unit depth: ``E = pi rho_L R^2 R'^2 ln(R_inf/R) - 2 pi P_B0 R0^2 ln(R/R0)
      + pi p0 (R^2 - R0^2) + 2 pi S (R - R0)``, ``R_inf^2 = R_inf0^2 - R0^2 + R^2``;
      its time derivative vanishes exactly on eq. 15, a check on eq. 15's extra terms.
    * spherical: ``E = 2 pi rho_L R^3 R'^2 - 4 pi P_B0 R0^3 ln(R/R0) + 4/3 pi p0 (R^3 - R0^3)
      + 4 pi S (R^2 - R0^2)``; the shell replaces ``R^3`` in the kinetic term by
      ``R^4 (1/R - 1/R_inf)``, ``R_inf^3 = R_inf0^3 - R0^3 + R^3``.

    Not under gravity (``problem.g != 0`` is refused: nothing uses it there). ``p0`` is
    ``problem.p_inf.p0``: for a step of the ambient, the energy conserved after it is that of
    the problem at the new level, ``replace(problem, p_inf=AmbientPressure(p1))``.
    """
    if problem.g != 0.0:
        raise ValueError("energy: not derived under gravity (problem.g != 0)")
    R = np.asarray(R, dtype=float)
    V = np.asarray(dRdt, dtype=float)
    R0, pb0, rho, S, p0 = problem.R0, problem.P_B0, problem.rho_L, problem.S, problem.p_inf.p0
    lr = np.log(R / R0)
    if problem.model == "rp_planar":
        H = problem.R_inf0 - R0
        return 0.5 * rho * H * V ** 2 - pb0 * R0 * lr + p0 * (R - R0)
    if problem.model == "rp_circular":
        ri2 = problem.R_inf0 ** 2 - R0 ** 2 + R ** 2
        kin = math.pi * rho * R ** 2 * V ** 2 * 0.5 * np.log(ri2 / R ** 2)
        return (kin - 2 * math.pi * pb0 * R0 ** 2 * lr + math.pi * p0 * (R ** 2 - R0 ** 2)
                + 2 * math.pi * S * (R - R0))
    if problem.model == "rp_spherical":
        kin = 2.0 * math.pi * rho * R ** 3 * V ** 2
    else:
        ri = (problem.R_inf0 ** 3 - R0 ** 3 + R ** 3) ** (1.0 / 3.0)
        kin = 2.0 * math.pi * rho * R ** 4 * (1.0 / R - 1.0 / ri) * V ** 2
    return (kin - 4 * math.pi * pb0 * R0 ** 3 * lr + 4.0 / 3.0 * math.pi * p0 * (R ** 3 - R0 ** 3)
            + 4 * math.pi * S * (R ** 2 - R0 ** 2))


def _liquid_and_gas(phases: Any) -> tuple[Any, Any]:
    """The scene's liquid (incompressible) and gas (isothermal) phases, by model, else by name."""
    items = dict(phases).items()
    liquid = next((p for _, p in items if getattr(p, "model", "") == "incompressible"), None)
    gas = next((p for _, p in items if getattr(p, "model", "") == "isothermal"), None)
    liquid = liquid if liquid is not None else dict(phases).get("liquid")
    gas = gas if gas is not None else dict(phases).get("gas")
    return liquid, gas


def _gravity(cfg: Any, model: str, gas: Any) -> tuple[float, float]:
    """``(g, c^2)`` for the reference: ``g = -gravity[-1]`` from ``[physics] gravity`` and ``c^2``
    from the gas phase. Only ``rp_planar`` carries gravity, and only along the slab's axis
    (the last) pointing to -y, the floor (there ``[phase.gas] rho`` is the gas's top density,
    ``scene.stratified_gas``); anything else is refused rather than compared wrongly."""
    phys = getattr(cfg, "physics", None)
    grav = None if phys is None else getattr(phys, "gravity", None)
    if grav is None or not any(float(c) for c in grav):
        return 0.0, math.inf
    if model != "rp_planar":
        raise InputError(f"physics.gravity: the {model} reference does not carry gravity")
    if any(float(c) for c in grav[:-1]) or not float(grav[-1]) < 0.0:
        raise InputError("physics.gravity: rp_planar takes gravity only along -y (the last axis, onto the floor)")
    if gas is None or getattr(gas, "c", None) is None:
        raise InputError("physics.gravity: rp_planar under gravity needs the isothermal gas phase's c")
    return -float(grav[-1]), float(gas.c) ** 2


def problem_from_config(cfg: Any) -> Optional[RPProblem]:
    """The scene's RP problem (``[reference]``, ``[ambient]``, phases, surface tension, gravity),
    or None when ``reference.model = "none"``. ``P_B0`` defaults to the gas phase's ``rho c^2``
    (under gravity the pressure at the gas's top, where ``rho`` is stated)."""
    ref = cfg.reference
    if ref.model in (None, "none"):
        return None
    liquid, gas = _liquid_and_gas(cfg.phases)
    if liquid is None:
        raise InputError("reference: the scene has no incompressible (liquid) phase")
    P_B0 = ref.P_B0
    if P_B0 is None:
        if gas is None or getattr(gas, "c", None) is None:
            raise InputError("reference.P_B0: not given and the scene has no isothermal gas phase")
        P_B0 = gas.rho * gas.c ** 2
    st = getattr(cfg, "surface_tension", None)
    g, c2 = _gravity(cfg, ref.model, gas)
    return RPProblem(model=ref.model, R0=float(ref.R0),
                     R_inf0=None if ref.R_inf is None else float(ref.R_inf),
                     P_B0=float(P_B0), rho_L=float(liquid.rho),
                     p_inf=ambient_from_config(cfg.ambient),
                     S=0.0 if st is None else float(st.sigma),
                     nu_L=float(getattr(liquid, "nu", 0.0) or 0.0), g=g, c2=c2)
