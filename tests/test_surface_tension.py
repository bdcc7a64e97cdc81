"""Surface tension (CSF, Adami) on lattices: normal, curvature, force balance, pressure jump."""
import math

import numpy as np
import pytest

from cisph_par import GAS, LIQUID
from cisph_par.integrator import lattice_constants
from cisph_par.kernels import get_kernel
from cisph_par.neighbors import build_pairs
from cisph_par.physics import make_geom
from cisph_par.physics import surface_tension as st
from cisph_par.scene import lattice

K = get_kernel("wendland_c2", 2)


def geom(x, phase, h, n_owned=None):
    n_owned = len(x) if n_owned is None else n_owned
    pairs = build_pairs(x, n_owned, K.support * h)
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    return make_geom(i, j, x, K, h, n_owned, phase[i], phase[j])


def interface_rows(g, dx):
    """Particles with a particle of the other phase within 1.5 dx."""
    near = ((g.phi != g.phj) & (g.r < 1.5 * dx)).astype(float)
    return np.bincount(g.i, weights=near, minlength=g.n_owned) > 0


def bubble(R, kind, ratio=10.0, drop=False):
    dx = R / 10
    h = 1.3 * dx
    L = R + 6 * dx
    x = lattice([-L, -L], [L, L], dx, kind, origin=[-L, -L])   # centre (0,0) is a cell corner
    r = np.hypot(x[:, 0], x[:, 1])
    inner, outer = (LIQUID, GAS) if drop else (GAS, LIQUID)
    phase = np.where(r <= R, inner, outer).astype(np.int8)
    rho = np.where(phase == GAS, 1000.0 / ratio, 1000.0)
    vol = np.full(len(x), dx * dx)
    m = lattice_constants(K, h, dx, 2, "square")["moment"]
    return x, r, phase, rho, vol, h, dx, m, geom(x, phase, h)


def test_flat_interface_zero_curvature_normal_along_axis():
    dx, h = 0.1, 0.13
    x = lattice([0, 0], [3.0, 2.0], dx)
    phase = np.where(x[:, 1] < 1.0, GAS, LIQUID).astype(np.int8)
    g = geom(x, phase, h)
    vol = np.full(len(x), dx * dx)
    m = lattice_constants(K, h, dx, 2, "square")["moment"]
    rho = np.where(phase == GAS, 1.0, 1000.0)
    acc, n, kappa = st.csf_accel(g, phase, vol, rho, 1.0, h, m, return_parts=True)
    mid = np.abs(x[:, 0] - 1.5) < 0.5                  # > 2 supports from the x edges
    band = mid & (np.abs(x[:, 1] - 1.0) < 1.5 * h)
    assert band.sum() > 20
    assert np.allclose(n[band, 0], 0.0, atol=1e-12)
    assert np.all(n[band, 1] > 0)                      # from the gas (below) into the liquid
    assert np.max(np.abs(kappa[mid])) < 1e-9
    assert np.max(np.abs(acc[mid])) < 1e-9
    # the colour jump: the integral of n across the interface is 1 (after the moment)
    col = mid & (np.abs(x[:, 0] - 1.45) < 1e-9)
    assert abs(np.sum(n[col, 1]) * dx - 1.0) < 1e-6


@pytest.mark.parametrize("kind", ["square", "staggered"])
@pytest.mark.parametrize("R", [0.25, 0.5])
def test_bubble_curvature_force_balance_and_pressure_jump(R, kind):
    sigma = 1.0
    x, r, phase, rho, vol, h, dx, m, g = bubble(R, kind)
    acc, n, kappa = st.csf_accel(g, phase, vol, rho, sigma, h, m, return_parts=True)
    rows = interface_rows(g, dx)
    # measured (R/dx = 10): mean kappa R = 1.016 (square), 1.019 (staggered)
    assert abs(np.mean(kappa[rows]) * R - 1.0) < 0.05
    raw = st.curvature(g, n, vol, h)                  # before smoothing: 1.021 both
    assert abs(np.mean(raw[rows]) * R - 1.0) < 0.05
    f = acc * rho[:, None]                            # force per unit volume
    er = x / np.maximum(r, 1e-12)[:, None]
    # it points into the gas (the gas is at the higher pressure)
    assert np.sum(vol * np.einsum("ak,ak->a", f, er)) < 0
    total = np.sum(vol * np.hypot(f[:, 0], f[:, 1]))   # ~ 2 pi sigma
    net = np.sum(vol[:, None] * f, axis=0)
    assert np.max(np.abs(net)) < 1e-3 * total          # 1e-15 square, 6e-4 staggered
    # upper half: the force on it balances the jump over the chord, -(sigma/R) 2R = -2 sigma
    up = x[:, 1] > 0
    Fy = np.sum(vol[up] * f[up, 1])
    assert abs(Fy / (-2.0 * sigma) - 1.0) < 0.05      # measured 1.010, 1.018
    # implied pressure jump: integral of the normal force across the interface, per length
    dp = -np.sum(vol * np.einsum("ak,ak->a", f, er)) / (2 * math.pi * R)
    assert abs(dp / (sigma / R) - 1.0) < 0.05         # measured 1.016, 1.019


def test_drop_has_negative_curvature_and_inward_force():
    R = 0.5
    x, r, phase, rho, vol, h, dx, m, g = bubble(R, "square", drop=True)
    acc, n, kappa = st.csf_accel(g, phase, vol, rho, 1.0, h, m, return_parts=True)
    rows = interface_rows(g, dx)
    assert abs(np.mean(kappa[rows]) * R + 1.0) < 0.05
    er = x / np.maximum(r, 1e-12)[:, None]
    assert np.sum(vol * np.einsum("ak,ak->a", acc * rho[:, None], er)) < 0   # into the drop


@pytest.mark.parametrize("kind", ["square", "staggered"])
@pytest.mark.parametrize("ratio", [10.0, 1000.0])
def test_adami_pressure_jump_and_equal_accelerations(ratio, kind):
    R, sigma = 0.5, 1.0
    x, r, phase, rho, vol, h, dx, m, g = bubble(R, kind, ratio)
    w0 = float(K.w(0.0, h))
    acc = st.adami_accel(g, phase, vol, rho, sigma, h, m, w0=w0)
    f = acc * rho[:, None]
    er = x / np.maximum(r, 1e-12)[:, None]
    dp = -np.sum(vol * np.einsum("ak,ak->a", f, er)) / (2 * math.pi * R)
    assert abs(dp / (sigma / R) - 1.0) < 0.08        # measured 0.943-1.008
    total = np.sum(vol * np.hypot(f[:, 0], f[:, 1]))
    assert np.max(np.abs(np.sum(vol[:, None] * f, axis=0))) < 1e-2 * total
    a = np.hypot(acc[:, 0], acc[:, 1])
    # the point of the model: the gas is not accelerated rho_L/rho_g times more than the liquid
    assert a[phase == GAS].max() < 2.0 * a[phase == LIQUID].max()
    a_csf = np.hypot(*st.csf_accel(g, phase, vol, rho, sigma, h, m).T)
    assert a_csf[phase == GAS].max() > 0.3 * ratio * a_csf[phase == LIQUID].max()


def test_ghost_rows_need_an_exchange():
    R = 0.5
    x, r, phase, rho, vol, h, dx, m, g_all = bubble(R, "square")
    inner = r < R + 3 * dx
    order = np.argsort(~inner, kind="stable")
    x, phase, rho = x[order], phase[order], rho[order]
    nq = int(inner.sum())
    g = geom(x, phase, h, nq)
    with pytest.raises(ValueError, match="exchange"):
        st.csf_accel(g, phase, vol, rho, 1.0, h, m)
    # a (serial) exchange: compute the owned values of the full list and extend with them
    g_full = geom(x, phase, h)
    n_full = st.interface_normal(g_full, phase, vol, m)
    k_full = st.curvature(g_full, n_full, vol, h)       # raw: what the smoothing pass exchanges
    ref = st.csf_accel(g_full, phase, vol, rho, 1.0, h, m)

    def exchange(owned):
        full = n_full if owned.ndim == 2 else k_full   # the ghosts' values from their owner
        out = full.copy()
        out[:nq] = owned
        return out
    acc = st.csf_accel(g, phase, vol, rho, 1.0, h, m, exchange=exchange)
    deep = r[order][:nq] < R + dx                      # their support lies in the owned rows' band
    assert np.allclose(acc[deep], ref[:nq][deep], rtol=1e-12, atol=1e-15)


def test_capillary_dt():
    h, s = 0.065, 1.0
    assert st.capillary_dt(h, s, 1000.0, 100.0) == pytest.approx(
        0.125 * math.sqrt(1100.0 * h ** 3 / (2 * math.pi)), rel=1e-14)
    assert st.capillary_dt(h, s, 1000.0, 1.0) == pytest.approx(0.0261461, rel=1e-6)
    assert st.capillary_dt(h, 0.0, 1000.0, 1.0) == math.inf


@pytest.mark.parametrize("name", ["laplace_static", "circular_rp_10", "circular_rp_100",
                                  "circular_rp_1000"])
def test_circular_scenes_load_in_equilibrium(name):
    from pathlib import Path
    from cisph_par import config, scene
    cfg = config.load(Path(__file__).parents[1] / "config" / f"{name}.toml")
    assert cfg.surface_tension.sigma == 1.0
    gas = cfg.phases["gas"]
    # P_B0 = rho_g c^2 = P_inf(0) + S/R0
    assert gas.rho * gas.c ** 2 == pytest.approx(cfg.ambient.p0 + 1.0 / 0.5, rel=1e-12)
    p = scene.build(cfg)
    gas_rows = p.phase == GAS
    # the ring-filled bubble's area is exact (each point carries its ring's share), so R0 = 0.5
    a_gas = float(np.sum(p.m[gas_rows] / p.rho[gas_rows]))
    assert a_gas == pytest.approx(math.pi * 0.25, rel=1e-12)
