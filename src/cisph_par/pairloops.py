"""Compiled pair loops (numba): the sums over particle pairs that numpy makes slow.

Why compiled: a numpy pair sum gathers, multiplies and masks in whole-array passes, each a new
temporary the size of the pair list, and at a few thousand particles (a gas sub-step) the calls
themselves cost as much as the arithmetic. One loop per sum reads each pair once and writes only
the per-row result (docs/validation.md, "Compiled pair loops"). The functions here are the
numerics only; the physics models call them and say what they mean.

Conventions as in :mod:`cisph_par.physics`: pairs ``p`` with rows ``i[p]`` (owned, sorted) and
neighbours ``j[p]``, ``r_ab = x_a - x_b``. Every function is compiled on first use and cached
on disk beside this file, so a run after the first pays a load, not a compile.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# kernel shapes by number (kernels.Kernel.shape_id); f(q) and f'(q) of kernels.py's table
WENDLAND, WENDLAND_1D, CUBIC, QUINTIC = 0, 1, 2, 3


@njit(cache=True)
def _shape(kind: int, q: float):
    """``(f(q), f'(q))`` of the kernel shape ``kind`` (kernels.py gives the formulas)."""
    if kind == WENDLAND:
        t = max(1.0 - 0.5 * q, 0.0)
        t3 = t * t * t
        return t3 * t * (2.0 * q + 1.0), -5.0 * q * t3
    if kind == WENDLAND_1D:
        t = max(1.0 - 0.5 * q, 0.0)
        return t * t * t * (1.5 * q + 1.0), -3.0 * q * t * t
    if kind == CUBIC:
        a2, a1 = max(2.0 - q, 0.0), max(1.0 - q, 0.0)
        return 0.25 * a2 ** 3 - a1 ** 3, -0.75 * a2 * a2 + 3.0 * a1 * a1
    a3, a2, a1 = max(3.0 - q, 0.0), max(2.0 - q, 0.0), max(1.0 - q, 0.0)
    return (a3 ** 5 - 6.0 * a2 ** 5 + 15.0 * a1 ** 5,
            -5.0 * (a3 ** 4 - 6.0 * a2 ** 4 + 15.0 * a1 ** 4))


@njit(cache=True)
def geometry(i, j, x, kind, sigma, h, eps2):
    """Per pair: ``r_ab``, ``r``, ``W``, ``grad_a W = W' r_ab / r`` (0 at ``r = 0``) and eq. 2's
    ``F = W' r / (r^2 + eps2)``, for the kernel shape ``kind`` normalised by ``sigma``
    (``sigma_d / h^d``)."""
    npair, dim = len(i), x.shape[1]
    rij = np.empty((npair, dim))
    r = np.empty(npair)
    w = np.empty(npair)
    gradw = np.empty((npair, dim))
    F = np.empty(npair)
    for p in range(npair):
        a, b = i[p], j[p]
        s = 0.0
        for k in range(dim):
            d = x[a, k] - x[b, k]
            rij[p, k] = d
            s += d * d
        rr = np.sqrt(s)
        f, df = _shape(kind, rr / h)
        dw = sigma / h * df
        r[p] = rr
        w[p] = sigma * f
        g = dw / rr if rr > 0.0 else 0.0
        for k in range(dim):
            gradw[p, k] = rij[p, k] * g
        F[p] = dw * rr / (s + eps2)
    return rij, r, w, gradw, F


@njit(cache=True)
def geometry_2d(i, j, x, kind, sigma, h, eps2):
    """:func:`geometry` written out for ``dim = 2`` (the common case; a third faster than the
    loop over the dimension)."""
    npair = len(i)
    rij = np.empty((npair, 2))
    r = np.empty(npair)
    w = np.empty(npair)
    gradw = np.empty((npair, 2))
    F = np.empty(npair)
    for p in range(npair):
        a, b = i[p], j[p]
        d0, d1 = x[a, 0] - x[b, 0], x[a, 1] - x[b, 1]
        s = d0 * d0 + d1 * d1
        rr = np.sqrt(s)
        f, df = _shape(kind, rr / h)
        dw = sigma / h * df
        rij[p, 0], rij[p, 1], r[p], w[p] = d0, d1, rr, sigma * f
        g = dw / rr if rr > 0.0 else 0.0
        gradw[p, 0], gradw[p, 1] = d0 * g, d1 * g
        F[p] = dw * rr / (s + eps2)
    return rij, r, w, gradw, F


@njit(cache=True)
def scatter_rows(i, values, n):
    """``out[a, k] = sum of values[p, k] over the pairs with i[p] = a``."""
    out = np.zeros((n, values.shape[1]))
    for p in range(len(i)):
        for k in range(values.shape[1]):
            out[i[p], k] += values[p, k]
    return out


@njit(cache=True)
def scatter_scaled(i, c, vec, n):
    """``out[a] = sum_p c_p vec_p`` over the pairs of row ``a``: a kernel-gradient sum with a
    per-pair coefficient, without the (pairs, dim) product."""
    out = np.zeros((n, vec.shape[1]))
    for p in range(len(i)):
        a, cp = i[p], c[p]
        for k in range(vec.shape[1]):
            out[a, k] += cp * vec[p, k]
    return out


@njit(cache=True)
def viscous_sum(i, j, nu, vol, F, v, n):
    """``out[a] = sum_b 2 nu_ab V_b F_ab (v_a - v_b)`` over the pairs of row ``a``."""
    out = np.zeros((n, v.shape[1]))
    for p in range(len(i)):
        if nu[p] == 0.0:
            continue
        a, b = i[p], j[p]
        c = 2.0 * nu[p] * vol[b] * F[p]
        for k in range(v.shape[1]):
            out[a, k] += c * (v[a, k] - v[b, k])
    return out


@njit(cache=True)
def scatter_outer(i, a, b, n):
    """``out[r] = sum_p a_p (x) b_p`` over the pairs of row ``r``, (n, d, d)."""
    d = a.shape[1]
    out = np.zeros((n, d, d))
    for p in range(len(i)):
        r = i[p]
        for k in range(d):
            for m in range(d):
                out[r, k, m] += a[p, k] * b[p, m]
    return out


@njit(cache=True)
def corrected_sums(i, j, rows, vol, gradw, rij, pj, p, n):
    """For the owned ``rows``: ``D_a = sum_b V_b (p_b - p_a) grad_a W_ab`` (``p_b`` per pair,
    ``pj``) and the Bonet–Lok matrix ``M_a = -sum_b V_b r_ab (x) grad_a W_ab``, in one pass."""
    d = gradw.shape[1]
    D = np.zeros((n, d))
    M = np.zeros((n, d, d))
    for q in range(len(i)):
        a = i[q]
        if not rows[a]:
            continue
        v = vol[j[q]]
        c = v * (pj[q] - p[a])
        for k in range(d):
            D[a, k] += c * gradw[q, k]
            for m in range(d):
                M[a, k, m] -= rij[q, k] * v * gradw[q, m]
    return D, M


@njit(cache=True)
def gas_density_sums(i, j, phi, phj, gas, m, vol, w, r, kind, sigma, h, n):
    """Per gas row, ``sum_{b gas} m_b W_ab`` and ``sum_{b not gas} V_b W_ab``: with the pairs'
    ``W`` (``kind`` < 0), or with the kernel shape ``kind`` (``sigma``, ``h``) at ``r``."""
    own, other = np.zeros(n), np.zeros(n)
    for p in range(len(i)):
        if phi[p] != gas:
            continue
        wp = w[p] if kind < 0 else sigma * _shape(kind, r[p] / h)[0]
        b = j[p]
        if phj[p] == gas:
            own[i[p]] += m[b] * wp
        else:
            other[i[p]] += vol[b] * wp
    return own, other


@njit(cache=True)
def seen_pressures(i, j, phi, phj, p, p_wall, p_seen, jump, theta, use, liquid, gas, wall):
    """Per pair, the pressure row ``a`` sees of its neighbour ``b``: ``p_b``; for a liquid row,
    a wall's ``p_wall`` and a gas's ``p_seen`` less the capillary ``jump`` (a gas row sees a
    liquid's plus it), the gas's ghost value ``p_a + (p_b - p_a) / theta``. ``use`` switches
    the four on (wall, seen, jump, ghost)."""
    out = np.empty(len(i))
    for q in range(len(i)):
        a, b = i[q], j[q]
        pb = p[b]
        liq_row, gas_row = phi[q] == liquid, phi[q] == gas
        lg = liq_row and phj[q] == gas
        if use[0] and liq_row and phj[q] == wall:
            pb = p_wall[b]
        if use[1] and lg:
            pb = p_seen[b]
        if use[2]:
            if lg:
                pb -= jump[b]
            elif gas_row and phj[q] == liquid:
                pb += jump[b]
        if use[3] and lg:
            pb = p[a] + (pb - p[a]) / theta[q]
        out[q] = pb
    return out


@njit(cache=True)
def pressure_sum(i, j, phi, pj, p, vol, vol_liq, skip, p_inf, liquid, gas, gradw, n):
    """``sum_b V_b c_ab grad_a W_ab`` per row not in ``skip``: ``c = p_a + p_b`` for a gas row
    (eq. 1), ``p_b - P_inf`` for a liquid row (eq. 6, its volumes ``vol_liq``), 0 otherwise."""
    d = gradw.shape[1]
    out = np.zeros((n, d))
    for q in range(len(i)):
        a = i[q]
        if skip[a]:
            continue
        if phi[q] == gas:
            c = vol[j[q]] * (p[a] + pj[q])
        elif phi[q] == liquid:
            c = vol_liq[j[q]] * (pj[q] - p_inf)
        else:
            continue
        for k in range(d):
            out[a, k] += c * gradw[q, k]
    return out


# ---- loops over a subset of the pairs: ``sel`` their indices (sorted by row) in the full list,
# so that the per-step pair arrays are read in place and never gathered

@njit(cache=True)
def liquid_support(sel, i, j, phj, gas, vol, w, gradw, F, n):
    """The liquid rows' kernel sums for the ghost boundary, in one pass: ``sum V_b W``, the same
    over non-gas ``b``, ``sum_{b gas} V_b grad W`` (towards the gas), ``-sum V_b grad W``
    (towards the free surface) and ``sum V_b |F|``."""
    d = gradw.shape[1]
    total, own, geo = np.zeros(n), np.zeros(n), np.zeros(n)
    to_gas, to_fs = np.zeros((n, d)), np.zeros((n, d))
    for p in sel:
        a, v = i[p], vol[j[p]]
        vw = v * w[p]
        total[a] += vw
        geo[a] += v * abs(F[p])
        is_gas = phj[p] == gas
        if not is_gas:
            own[a] += vw
        for k in range(d):
            to_fs[a, k] -= v * gradw[p, k]
            if is_gas:
                to_gas[a, k] += v * gradw[p, k]
    return total, own, to_gas, to_fs, geo


@njit(cache=True)
def outermost_above(sel, i, phj, liquid, rij, w, normal, dx, n):
    """Per row, the largest ``s = n_a . (r_b - r_a)`` over the liquid neighbours with
    ``s > dx/2``, a tangential offset under ``dx`` and ``W > 0`` (0 when none)."""
    top = np.zeros(n)
    d = rij.shape[1]
    for p in sel:
        if phj[p] != liquid or w[p] <= 0.0:
            continue
        a = i[p]
        s, r2 = 0.0, 0.0
        for k in range(d):
            s -= normal[a, k] * rij[p, k]
            r2 += rij[p, k] * rij[p, k]
        if s > 0.5 * dx and np.sqrt(max(r2 - s * s, 0.0)) < dx and s > top[a]:
            top[a] = s
    return top


@njit(cache=True)
def ghost_theta(sel, i, phj, gas, rij, normal, dist, floor, npairs):
    """Per pair of the full list, ``theta = max(d_a / s, floor)`` for a gas neighbour at the
    normal distance ``s = -n_a . r_ab`` beyond the interface distance ``d_a`` (1 otherwise)."""
    th = np.ones(npairs)
    d = rij.shape[1]
    for p in sel:
        if phj[p] != gas:
            continue
        a = i[p]
        s = 0.0
        for k in range(d):
            s -= normal[a, k] * rij[p, k]
        if s > dist[a]:
            th[p] = max(dist[a] / max(s, 1e-300), floor)
    return th


@njit(cache=True)
def phase_share(sel, i, j, phj, phase, vol, w, n):
    """Per row, ``sum V_b W_ab`` over the neighbours of ``phase`` and over all."""
    part, total = np.zeros(n), np.zeros(n)
    for p in sel:
        vw = vol[j[p]] * w[p]
        total[i[p]] += vw
        if phj[p] == phase:
            part[i[p]] += vw
    return part, total


@njit(cache=True)
def carried_shepard(sel, i, j, use, vol, w, p, rho, rij, body, n):
    """Per row, ``num = sum V_b W_ab (p_b + rho_b body . r_ab)`` and ``den = sum V_b W_ab`` over
    the pairs ``sel[k]`` where ``use[k]`` holds: a Shepard average of neighbours' pressures
    carried along a body force's hydrostatic gradient (``body`` zero: the plain average)."""
    num, den = np.zeros(n), np.zeros(n)
    d = rij.shape[1]
    for k in range(len(sel)):
        if not use[k]:
            continue
        q = sel[k]
        a, b = i[q], j[q]
        carry = 0.0
        for m in range(d):
            carry += body[m] * rij[q, m]
        vw = vol[b] * w[q]
        num[a] += vw * (p[b] + rho[b] * carry)
        den[a] += vw
    return num, den


@njit(cache=True)
def deep_gas_average(sel, i, j, phj, liquid, gas, vol, w, gradw, rij, p, rho, body, share,
                     dx, n):
    """The interface row's pressures: for each row whose kernel sum is more than ``share``
    liquid, the carried Shepard average of its gas neighbours deeper than ``dx/2`` along the
    direction of the liquid, ``n_a = sum_{b liquid} V_b grad_a W_ab`` (normalised). Returns
    the rows that got one and the averages. ``sel`` sorted by row, so a row's pairs are one
    run of it."""
    d = rij.shape[1]
    done, out = np.zeros(n, np.bool_), np.zeros(n)
    nrm = np.zeros(d)
    start = 0
    while start < len(sel):
        a = i[sel[start]]
        stop = start
        liq, tot = 0.0, 0.0
        for k in range(d):
            nrm[k] = 0.0
        while stop < len(sel) and i[sel[stop]] == a:
            q = sel[stop]
            vw = vol[j[q]] * w[q]
            tot += vw
            if phj[q] == liquid:
                liq += vw
                for k in range(d):
                    nrm[k] += vol[j[q]] * gradw[q, k]
            stop += 1
        if liq > share * max(tot, 1e-300):
            mag = 0.0
            for k in range(d):
                mag += nrm[k] * nrm[k]
            mag = np.sqrt(mag)
            num, den = 0.0, 0.0
            for m in range(start, stop):
                q = sel[m]
                if phj[q] != gas:
                    continue
                s, carry = 0.0, 0.0
                for k in range(d):
                    if mag > 0.0:
                        s -= nrm[k] / mag * rij[q, k]
                    carry += body[k] * rij[q, k]
                if s < -0.5 * dx:
                    b = j[q]
                    vw = vol[b] * w[q]
                    num += vw * (p[b] + rho[b] * carry)
                    den += vw
            if den > 0.0:
                done[a] = True
                out[a] = num / den
        start = stop
    return done, out


@njit(cache=True)
def laplacian_rows(sel, i, j, phj, F, theta, vol, p, pos, row, n_rows, rho_l, liquid, wall,
                   wall_unknown):
    """The PPE's rows over the pairs ``sel`` of the liquid rows (``pos[a]`` a row's place among
    them): ``c_ab = 2 V_b F_ab / (rho_L theta_ab)``, per row ``sum c``, ``sum c p_b`` over the
    known neighbours and ``sum V_b |F_ab|``; and the CSR of the unknown neighbours (liquid, and
    walls when ``wall_unknown``), each row's first slot left for its diagonal."""
    cnt = np.zeros(n_rows, np.int64)
    for q in sel:
        if phj[q] == liquid or (wall_unknown and phj[q] == wall):
            cnt[pos[i[q]]] += 1
    indptr = np.zeros(n_rows + 1, np.int64)
    for r in range(n_rows):
        indptr[r + 1] = indptr[r] + cnt[r] + 1
    cols = np.empty(indptr[n_rows], np.int64)
    vals = np.empty(indptr[n_rows])
    fill = indptr[:-1] + 1
    csum, known, geo = np.zeros(n_rows), np.zeros(n_rows), np.zeros(n_rows)
    for q in sel:
        r, b = pos[i[q]], j[q]
        c = 2.0 * vol[b] * F[q] / rho_l / theta[q]
        geo[r] += vol[b] * abs(F[q])
        csum[r] += c
        if phj[q] == liquid or (wall_unknown and phj[q] == wall):
            cols[fill[r]] = row[b]
            vals[fill[r]] = c
            fill[r] += 1
        else:
            known[r] += c * p[b]
    return indptr, cols, vals, csum, known, geo


@njit(cache=True)
def divergence(sel, i, j, phj, liquid, vol, gradw, u, n):
    """``div(u)_a = -sum_{b liquid} V_b (u_a - u_b) . grad_a W_ab`` over the pairs ``sel``."""
    out = np.zeros(n)
    for p in sel:
        if phj[p] != liquid:
            continue
        a, b = i[p], j[p]
        s = 0.0
        for k in range(gradw.shape[1]):
            s += (u[a, k] - u[b, k]) * gradw[p, k]
        out[a] -= vol[b] * s
    return out



@njit(cache=True)
def normal_sum(i, j, c, fluid, vol, gradw, n):
    """``n_a = sum_b V_b (c_b - c_a) grad_a W_ab`` over the pairs of two ``fluid`` rows of
    different colour ``c`` (the CSF normal before its division by the lattice moment)."""
    out = np.zeros((n, gradw.shape[1]))
    for p in range(len(i)):
        a, b = i[p], j[p]
        if fluid[a] and fluid[b] and c[a] != c[b]:
            coef = vol[b] * (c[b] - c[a])
            for k in range(gradw.shape[1]):
                out[a, k] += coef * gradw[p, k]
    return out


@njit(cache=True)
def curvature_sums(i, j, ok, nhat, vol, gradw, rij, n):
    """Over the pairs of two ``ok`` rows (a valid normal, no wall):
    ``G_a = sum_b V_b (nhat_b - nhat_a) (x) grad_a W_ab`` and the Bonet–Lok
    ``M_a = -sum_b V_b r_ab (x) grad_a W_ab`` (symmetric, from its upper triangle), (n, d, d)."""
    d = gradw.shape[1]
    G = np.zeros((n, d, d))
    M = np.zeros((n, d, d))
    dn = np.empty(d)
    for p in range(len(i)):
        a, b = i[p], j[p]
        if not (ok[a] and ok[b]):
            continue
        vb = vol[b]
        for k in range(d):
            dn[k] = (nhat[b, k] - nhat[a, k]) * vb
        for k in range(d):
            for m in range(d):
                G[a, k, m] += dn[k] * gradw[p, m]
            for m in range(k, d):
                M[a, k, m] += rij[p, k] * (vb * gradw[p, m])
    for a in range(n):
        for k in range(d):
            for m in range(k, d):
                M[a, k, m] = -M[a, k, m]
                M[a, m, k] = M[a, k, m]
    return G, M


@njit(cache=True)
def shepard_sums(i, j, use, wk, w, v, n):
    """``num_a = sum_b wk_b W_ab v_b`` and ``den_a = sum_b wk_b W_ab`` over the pairs of two
    ``use`` rows: a weighted Shepard average's two sums."""
    num = np.zeros(n)
    den = np.zeros(n)
    for p in range(len(i)):
        a, b = i[p], j[p]
        if use[a] and use[b]:
            t = wk[b] * w[p]
            num[a] += t * v[b]
            den[a] += t
    return num, den

