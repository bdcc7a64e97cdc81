"""Comparing a run with its Rayleigh–Plesset reference: error measures, DFT, the paper's figures.

Plots use matplotlib's object interface with the Agg canvas (no pyplot, no display, no global
backend switch that could disturb other code in the process), and are written atomically.
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Any, Iterable, Optional, Sequence

import numpy as np


def _reference_at(t_ref: np.ndarray, X_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The reference at times ``t``: a cubic spline (the reference is smooth; its O(dt^4) error
    keeps interpolation out of the measured error), linear if there are too few samples."""
    if len(t_ref) >= 4:
        from scipy.interpolate import CubicSpline

        out = CubicSpline(t_ref, X_ref)(t)
    else:
        out = np.interp(t, t_ref, X_ref)
    # On a reference sample take it as is: a reference compared with itself gives exactly 0.
    k = np.minimum(np.searchsorted(t_ref, t), len(t_ref) - 1)
    hit = t_ref[k] == t
    out[hit] = X_ref[k[hit]]
    return out


def errors(t_run: Sequence[float], X_run: Sequence[float], t_ref: Sequence[float],
           X_ref: Sequence[float], window: Optional[tuple[float, float]] = None) -> dict[str, float]:
    """Errors of a run series against a reference on the time window ``[t0, t1]``.

    ``e_2 = ||X_run - X_ref||_2 / ||X_ref - X_ref(0)||_2`` and
    ``e_max = max|X_run - X_ref| / max|X_ref - X_ref(0)|``, the sums taken over the run's samples
    in the window, the reference interpolated at the run's times; ``X_ref(0)`` is the reference at
    ``t = 0`` (its initial value), so the errors are relative to the signal's excursion.
    A non-finite run sample in the window makes both errors infinite (the run failed there).
    Returns ``e_2``, ``e_max``, the number of samples ``n`` and the window actually covered.
    """
    t_run = np.asarray(t_run, dtype=float)
    X_run = np.asarray(X_run, dtype=float)
    t_ref = np.asarray(t_ref, dtype=float)
    X_ref = np.asarray(X_ref, dtype=float)
    t0, t1 = (t_run[0], t_run[-1]) if window is None else (float(window[0]), float(window[1]))
    # The reference is never extrapolated: only run samples inside its span count.
    tol = 1e-9 * (abs(t_ref[-1]) + 1.0)
    sel = (t_run >= t0) & (t_run <= t1) & (t_run >= t_ref[0] - tol) & (t_run <= t_ref[-1] + tol)
    if not np.any(sel):
        raise ValueError(f"no run samples in the window [{t0:g}, {t1:g}]")
    ts, xs = t_run[sel], X_run[sel]
    xr = _reference_at(t_ref, X_ref, ts)
    x0 = float(X_ref[0])  # a reference starts at t = 0
    exc = xr - x0
    out = {"n": int(ts.size), "t0": float(ts[0]), "t1": float(ts[-1])}
    if not np.all(np.isfinite(xs)):
        out.update(e_2=math.inf, e_max=math.inf)
        return out
    diff = xs - xr
    den2, denm = float(np.linalg.norm(exc)), float(np.max(np.abs(exc)))
    out["e_2"] = float(np.linalg.norm(diff)) / den2 if den2 > 0 else math.inf
    out["e_max"] = float(np.max(np.abs(diff))) / denm if denm > 0 else math.inf
    return out


def _vertex(t: np.ndarray, x: np.ndarray, k: int) -> tuple[float, float]:
    """The vertex of the parabola through samples ``k-1, k, k+1`` (any spacing): the extremum
    between samples to third order in the spacing; the sample itself if the three are not
    curved."""
    (t0, t1, t2), (x0, x1, x2) = t[k - 1:k + 2], x[k - 1:k + 2]
    d01, d12 = (x1 - x0) / (t1 - t0), (x2 - x1) / (t2 - t1)
    c = (d12 - d01) / (t2 - t0)             # x = x1 + b (s - t1) + c (s - t1)^2 + ...
    if not c > 0.0:
        return float(t1), float(x1)
    b = d01 + c * (t1 - t0)
    ts = float(np.clip(t1 - b / (2.0 * c), t0, t2))
    return ts, float(x1 + b * (ts - t1) + c * (ts - t1) ** 2)


def first_minimum(t: Sequence[float], x: Sequence[float], rise: float = 0.1) -> tuple[float, float]:
    """The first minimum of the series ``x(t)``: ``(t_min, x_min)``, the vertex of the parabola
    through the lowest sample and its two neighbours (:func:`_vertex`).

    A sample counts as the minimum when it is below its neighbours and ``x`` then climbs by at
    least ``rise`` times its excursion ``x(0) - x_min`` before it falls below it again: a wiggle
    of the sampled run on the way down (a gas ringing, a noisy row) is not the collapse's
    turning point, and a run that stops at its minimum has not shown one. Returns
    ``(nan, nan)`` when there is none (no collapse, or not yet, or a non-finite sample first)."""
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    bad = np.flatnonzero(~np.isfinite(x))
    n = int(bad[0]) if bad.size else x.size
    for k in range(1, n - 1):
        if not (x[k] < x[k - 1] and x[k] <= x[k + 1]):
            continue
        below = np.flatnonzero(x[k + 1:n] < x[k])
        j = k + 1 + int(below[0]) if below.size else n
        if np.max(x[k:j]) - x[k] >= rise * (x[0] - x[k]) and x[0] > x[k]:
            return _vertex(t, x, k)
    return math.nan, math.nan


def first_minimum_errors(t_run: Sequence[float], R_run: Sequence[float], t_ref: Sequence[float],
                         R_ref: Sequence[float]) -> dict[str, float]:
    """The first minimum radius and its time, run against reference (:func:`first_minimum`
    on each): ``R_min``, ``t_min`` of both, and the relative errors
    ``e_Rmin = R_min_run / R_min_ref - 1``, ``e_tmin = t_min_run / t_min_ref - 1`` and
    ``e_Rmin_exc = (R_min_run - R_min_ref) / (R_ref(0) - R_min_ref)``, the radius error
    relative to the reference's excursion, as ``e_R`` is. Why both: a collapse is judged by
    how deep and how soon it turns (issue 16's criterion), which an error over a window
    mixes with the phase of the later rebounds. NaN where the run shows no minimum."""
    tr, xr = first_minimum(t_run, R_run)
    tf, xf = first_minimum(t_ref, R_ref)
    exc = float(np.asarray(R_ref, dtype=float)[0]) - xf
    return {"R_min_run": xr, "t_min_run": tr, "R_min_ref": xf, "t_min_ref": tf,
            "e_Rmin": xr / xf - 1.0, "e_tmin": tr / tf - 1.0,
            "e_Rmin_exc": (xr - xf) / exc if exc > 0.0 else math.nan}


def crossing_frequency(t: Sequence[float], x: Sequence[float]) -> tuple[float, int]:
    """Frequency from the upward zero crossings of ``x`` (linearly interpolated: the signal is
    nearly straight at a crossing), and the number of whole periods it spans. Upward only: the
    O(amplitude) mean shift of a nonlinear oscillation moves up and down crossings in opposite
    directions. Returns ``(nan, 0)`` with fewer than two crossings."""
    t, x = np.asarray(t, float), np.asarray(x, float)
    s = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    if len(s) < 2:
        return float("nan"), 0
    tc = t[s] - x[s] * (t[s + 1] - t[s]) / (x[s + 1] - x[s])
    return (len(tc) - 1) / (tc[-1] - tc[0]), len(tc) - 1


def dft(t: Sequence[float], x: Sequence[float], n: Optional[int] = None) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum of ``x(t)``.

    ``x`` is resampled linearly onto ``n`` (default ``len(t)``) uniform times spanning ``t``, its
    mean removed, then ``X_k = sum_j x_j exp(-2 pi i j k / n)``; the amplitude ``2|X_k|/n`` is that
    of a sinusoid on bin ``f_k = k / (n dt)``. Bin width ``1/(n dt)`` ~ 1/span.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    n = len(t) if n is None else int(n)
    if n < 4:
        raise ValueError("dft: need at least 4 finite samples")
    tu = np.linspace(t[0], t[-1], n)
    xu = np.interp(tu, t, x)
    xu = xu - xu.mean()
    amp = 2.0 * np.abs(np.fft.rfft(xu)) / n
    return np.fft.rfftfreq(n, d=tu[1] - tu[0]), amp


def dft_peaks(freqs: np.ndarray, amp: np.ndarray, n: int = 2) -> list[tuple[float, float]]:
    """The ``n`` largest local maxima of the spectrum (DC excluded), ``(frequency, amplitude)``,
    largest first; a maximum on the last bin counts if it exceeds its one neighbour."""
    a = np.asarray(amp, dtype=float)
    f = np.asarray(freqs, dtype=float)
    if a.size < 3:
        return []
    left = np.r_[-np.inf, a[:-1]]
    right = np.r_[a[1:], -np.inf]
    idx = np.nonzero((a > left) & (a >= right))[0]
    idx = idx[idx > 0]
    idx = idx[np.argsort(a[idx])[::-1]][: max(0, int(n))]
    return [(float(f[i]), float(a[i])) for i in idx]


def _save(fig: Any, path: str) -> None:
    """Write the figure next to ``path`` and rename it into place: never a half-written file."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.splitext(path)[1] or ".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def plot_fig2(path: str, t_ref: Sequence[float], R_ref: Sequence[float], P_ref: Sequence[float],
              t_run: Optional[Sequence[float]] = None, R_run: Optional[Sequence[float]] = None,
              P_run: Optional[Sequence[float]] = None, title: str = "",
              P_inf: Optional[tuple[Sequence[float], Sequence[float]]] = None) -> None:
    """Paper's Fig. 2 style: bubble pressure (top) and radius (bottom) against time, the run as
    markers over the RP reference as a line. Without a run it is the reference alone (rp.png).
    ``P_inf = (t, p)`` adds the ambient pressure to the pressure panel."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 6.0))
    ax_p, ax_r = fig.subplots(2, 1, sharex=True)
    ax_p.plot(t_ref, P_ref, "k-", lw=1.2, label="RP")
    ax_r.plot(t_ref, R_ref, "k-", lw=1.2, label="RP")
    if P_inf is not None:
        ax_p.plot(P_inf[0], P_inf[1], color="0.6", ls=":", lw=1.0, label=r"$P_\infty$")
    if t_run is not None:
        every = max(1, len(t_run) // 80)  # keep markers legible on long series
        if P_run is not None:
            ax_p.plot(t_run, P_run, "o", ms=3, mfc="none", color="C3", markevery=every, label="SPH")
        if R_run is not None:
            ax_r.plot(t_run, R_run, "o", ms=3, mfc="none", color="C3", markevery=every, label="SPH")
    ax_p.set_ylabel(r"$P_B$")
    ax_r.set_ylabel(r"$R$")
    ax_r.set_xlabel(r"$t$")
    for ax in (ax_p, ax_r):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        ax_p.set_title(title)
    fig.tight_layout()
    _save(fig, path)


def plot_fig3(path: str, spectra: Iterable[tuple[str, np.ndarray, np.ndarray]],
              f_forcing: Optional[float] = None, f_natural: Optional[float] = None,
              extra: Iterable[tuple[str, float]] = (), title: str = "") -> None:
    """Paper's Fig. 3 style: DFT amplitude of ``P_B`` against frequency for each ``(label, freqs,
    amp)``, the forcing frequency ``f_F`` dotted, the natural frequency ``f_N`` dash-dotted, and any
    ``extra`` ``(label, f)`` lines dashed (e.g. the planar gas-inertia frequency)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.0))
    ax = fig.subplots()
    fmax = 0.0
    styles = [("k-", 1.2), ("C3o--", 0.8), ("C0s--", 0.8)]
    for i, (label, f, a) in enumerate(spectra):
        st, lw = styles[min(i, len(styles) - 1)]
        ax.plot(f, a, st, lw=lw, ms=3, mfc="none", label=label)
        fmax = max(fmax, float(np.max(f)) if len(f) else 0.0)
    marks = [(f_forcing, r"$f_F$", ":", "C0"), (f_natural, r"$f_N$", "-.", "C0")]
    marks += [(f, lab, "--", "C2") for lab, f in extra]
    shown = [m[0] for m in marks if m[0] is not None]
    for f, lab, ls, col in marks:
        if f is not None:
            ax.axvline(f, color=col, ls=ls, lw=1.0, label=f"{lab} = {f:.4g}")
    if shown:
        # The interesting band: a few times the largest marked frequency, not the Nyquist tail.
        ax.set_xlim(0.0, min(fmax, 4.0 * max(shown)) if fmax > 0 else 4.0 * max(shown))
    ax.set_xlabel("frequency")
    ax.set_ylabel(r"DFT amplitude of $P_B$")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)


def _turn(fold: int) -> np.ndarray:
    c, s = math.cos(2 * math.pi / fold), math.sin(2 * math.pi / fold)
    return np.array([[c, -s], [s, c]])


def rotation_partner(x0: np.ndarray, fold: int, center=(0.0, 0.0),
                     tol: float = 1e-6) -> np.ndarray:
    """For each 2D point of ``x0``, the index of the point at its image under a turn by
    ``2 pi / fold`` about ``center`` (-1 where there is none within ``tol``): the map by which
    :func:`asymmetry` compares a run with its own symmetric image."""
    from scipy.spatial import cKDTree
    c = np.asarray(center, dtype=float)
    d, j = cKDTree(x0[:, :2] - c).query((x0[:, :2] - c) @ _turn(fold).T)
    return np.where(d < tol, j, -1)


def asymmetry(x: np.ndarray, v: np.ndarray, partner: np.ndarray, fold: int,
              center=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Per point ``a`` with a partner ``b`` (:func:`rotation_partner`, the rows in the order of
    its ``x0``, e.g. sorted by global id): ``|T(x_a - c) - (x_b - c)|`` and ``|T v_a - v_b|``, ``T``
    the turn. Both are zero, up to round-off, while a run keeps its packing's symmetry, and
    their growth shows when and where an instability breaks it (docs/validation.md, "100:1 at
    `dx = 0.025`: symmetry and late growth"). NaN without a partner."""
    T = _turn(fold)
    c = np.asarray(center, dtype=float)
    ok = partner >= 0
    b = np.where(ok, partner, 0)
    dx = np.linalg.norm((x[:, :2] - c) @ T.T - (x[b, :2] - c), axis=1)
    dv = np.linalg.norm(v[:, :2] @ T.T - v[b, :2], axis=1)
    return np.where(ok, dx, np.nan), np.where(ok, dv, np.nan)


# ----------------------------------------------------------------- the oscillating drop
def lamb_frequency_2d(n: int, sigma: float, rho_l: float, rho_g: float, R: float) -> float:
    """Angular frequency of mode ``n`` of a 2D (cylindrical) drop of radius ``R`` in an unbounded
    outer fluid, inviscid, small amplitude (Rayleigh 1879; Lamb, Hydrodynamics, sec. 275):

        omega^2 = (n^3 - n) sigma / ((rho_l + rho_g) R^3)

    (the inner potential ``r^n cos n theta``, the outer ``r^-n cos n theta``; the capillary
    pressure of ``r = R + a cos n theta`` is ``sigma (n^2 - 1) a / R^2``)."""
    return math.sqrt((n ** 3 - n) * sigma / ((rho_l + rho_g) * R ** 3))


def viscous_decay_2d(n: int, nu: float, R: float) -> float:
    """Amplitude decay rate of mode ``n`` of a 2D drop, small viscosity (the boundary layer
    ``sqrt(nu/omega)`` thin against ``R``), outer fluid negligible:

        gamma = 2 n (n - 1) nu / R^2

    from the dissipation of the potential flow ``phi = A r^n cos n theta``: ``D = 2 mu int
    e:e dA = mu oint d|u|^2/dr ds = 4 pi mu n^2 (n - 1) A^2 R^(2n-2)`` against the kinetic
    energy ``K = pi rho n A^2 R^(2n) / 2`` at the same ``A``, and ``2 gamma = <D>/E = D/(2 K)``
    (docs/validation.md, section 21; Lamb's 3D analogue is ``(n - 1)(2n + 1) nu / R^2``)."""
    return 2.0 * n * (n - 1) * nu / R ** 2


def mode2_deformation(eps: float) -> float:
    """``D = (Ixx - Iyy) / (Ixx + Iyy)`` of the area moments of ``r = R s(theta)``,
    ``s = (1 + eps cos 2 theta) / norm`` (scene.radial_scale; the norm cancels):
    ``int s^4 cos 2theta / int s^4 = (4 eps + 3 eps^3) / (2 + 6 eps^2 + 3 eps^4 / 4)``, ``2 eps``
    at first order."""
    return (4.0 * eps + 3.0 * eps ** 3) / (2.0 + 6.0 * eps ** 2 + 0.75 * eps ** 4)


def fit_damped_cosine(t: Sequence[float], x: Sequence[float],
                      omega0: Optional[float] = None) -> dict:
    """Least-squares fit of ``x(t) = A exp(-gamma t) cos(omega t + phi) + B`` (scipy's
    ``curve_fit``), started from ``omega0`` (default: the upward zero crossings of ``x`` less
    its mean, :func:`crossing_frequency`), ``gamma = 0``, ``A = x(0) - mean``. Returns ``A``,
    ``gamma``, ``omega``, ``phi``, ``B``, their standard errors (``d_...``), the residual's
    RMS and its ratio to ``|A|`` (``rel_rms``), and the periods spanned."""
    from scipy.optimize import curve_fit
    t, x = np.asarray(t, float), np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    if omega0 is None:
        f, _ = crossing_frequency(t, x - x.mean())
        omega0 = 2.0 * math.pi * f
    if not (omega0 > 0 and math.isfinite(omega0)) or len(t) < 6:
        raise ValueError("fit_damped_cosine: no oscillation to fit")

    def model(tt, A, g, w, ph, B):
        return A * np.exp(-g * (tt - t[0])) * np.cos(w * (tt - t[0]) + ph) + B
    p, cov = curve_fit(model, t, x, p0=[x[0] - x.mean(), 0.0, omega0, 0.0, x.mean()])
    err = np.sqrt(np.abs(np.diag(cov)))
    rms = float(np.sqrt(np.mean((x - model(t, *p)) ** 2)))
    if p[0] < 0:                                  # one sign for A: phi takes the half turn
        p[0], p[3] = -p[0], p[3] + math.pi
    names = ("A", "gamma", "omega", "phi", "B")
    out = {k: float(v) for k, v in zip(names, p)}
    out.update({f"d_{k}": float(e) for k, e in zip(names, err)})
    out.update(rms=rms, rel_rms=rms / abs(p[0]) if p[0] else math.inf,
               periods=float((t[-1] - t[0]) * p[2] / (2.0 * math.pi)))
    return out
