"""Ghost-fluid boundary values (physics/boundary.py): exact for linear pressure on lattices."""
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from cisph_par import GAS, LIQUID
from cisph_par.integrator import lattice_constants
from cisph_par.kernels import get_kernel
from cisph_par.neighbors import build_pairs
from cisph_par.physics import make_geom
from cisph_par.physics.boundary import (boundary_tables, curvature_at_interface,
                                       interface_gas_pressure, liquid_boundary)
from cisph_par.physics.ppe_rows import assemble_rows
from cisph_par.physics.pressure import pressure_accel
from cisph_par.scene import lattice

DX, H = 0.1, 0.13
K = get_kernel("wendland_c2", 2)
LC = lattice_constants(K, H, DX, 2, "square")
W0 = float(K.w(0.0, H))
TAB = boundary_tables(K, H, DX, 2)
Y_I, Y_S = 1.0, 2.0            # gas below y = 1, liquid up to the free surface at y = 2


def slab(gas_kind="square", squeeze=1.0):
    """Liquid rows in [Y_I, Y_S] over a gas block, periodic in x with width 1 (images carry their
    original's index in ``orig``, as ghosts carry their owner's PPE row). ``squeeze``: the gas
    compressed towards the interface by this factor along y."""
    liq = lattice([0, Y_I], [1.0, Y_S], DX)
    gas = lattice([0, Y_I - 0.6], [1.0, Y_I], DX, gas_kind, origin=[0, Y_I - 0.6])
    gas[:, 1] = Y_I - squeeze * (Y_I - gas[:, 1])
    base = np.vstack([liq, gas])
    phase0 = np.r_[np.full(len(liq), LIQUID), np.full(len(gas), GAS)].astype(np.int8)
    x = np.vstack([base, base + [1.0, 0.0], base - [1.0, 0.0]])
    phase = np.tile(phase0, 3)
    orig = np.tile(np.arange(len(base)), 3)
    n = len(liq)
    pairs = build_pairs(x, n, K.support * H)
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    g = make_geom(i, j, x, K, H, n, phase[i], phase[j])
    return x, n, g, phase, orig


def test_tables_are_the_lattice_sums():
    assert np.all(np.diff(TAB.C) >= 0) and TAB.C[-1] == pytest.approx(1.0)
    assert TAB.Q[0] == pytest.approx(LC["moment"] / 2, rel=1e-12)     # half the lattice moment
    M, Q = TAB.moments(np.array([TAB.d_max, 2 * TAB.d_max]))
    assert np.all(M == 0) and np.all(Q == 0)
    # the top row of a half lattice: its Shepard sum is C(dx/2), so its distance reads dx/2
    x = lattice([0, -1.0], [1.0, 0.0], DX)
    top = np.argmin(np.sum((x - [0.55, -0.05]) ** 2, axis=1))
    s = (W0 + np.sum(K.w(np.sqrt(np.sum((x - x[top]) ** 2, axis=1)), H)) - W0) * DX * DX
    assert TAB.distance(np.array([s / LC["sigma0"]]))[0] == pytest.approx(0.5 * DX, rel=1e-9)


@pytest.mark.parametrize("mode", ["ghost", "penalty"])
def test_eq6_gradient_of_a_linear_field_at_both_boundaries(mode):
    """Liquid pressure linear from p_I at the interface to P_inf at the surface, the gas flat at
    p_I: with ghost values every liquid row of the middle column gets the exact slope (the second
    row under the surface within 2%, where the gate leaves eq. 6 as it is)."""
    x, n, g, phase, orig = slab()
    mid = slice(None)
    vol = np.full(len(x), DX * DX)
    p_i, p_inf = 23.0, 20.0
    G = (p_i - p_inf) / (Y_S - Y_I)
    p = np.where(phase == LIQUID, p_i - G * (x[:, 1] - Y_I), p_i)
    gh = liquid_boundary(g, vol, W0, LC["sigma0"], LC["g_full"], TAB, DX) if mode == "ghost" \
        else None
    a = pressure_accel(g, p, np.full(len(x), 1000.0), vol, p_inf, np.full(n, LC["moment"]),
                       ghost=gh)
    ratio = a[mid, 1] / (G / 1000.0)
    y = x[:n][mid, 1]
    second = np.abs(y - (Y_S - 1.5 * DX)) < 1e-9
    if mode == "ghost":
        assert np.allclose(ratio[~second], 1.0, atol=1e-9)
        assert np.allclose(ratio[second], 1.0, atol=0.02)
        assert np.allclose(a[mid, 0], 0.0, atol=1e-12)
    else:                    # the flat fields beyond both boundaries: the rows next to them err
        assert np.max(np.abs(ratio - 1)) > 0.2


@pytest.mark.parametrize("squeeze", [0.94, 1.06])
def test_eq6_gradient_next_to_a_compressed_gas(squeeze):
    """The gas compressed (or stretched) by 6% along y: the liquid rows next to it have a full
    support, half of it on the gas's lattice. With the corrected gradient they get the exact
    slope (compressed; stretched within 0.3%, the rows whose gas lies beyond the reach of part
    of their support); the plain sum over the liquid lattice's moment is off by more than 0.4%,
    up to 3.4% (the slab's force per over-pressure followed the gas's compression, 1.008 at
    R = 2.33). The interface distance is the liquid's own share of a full kernel sum, so it
    does not move with the gas: with the share of the present sum it was off by 1.2% here."""
    import dataclasses
    x, n, g, phase, orig = slab("staggered", squeeze)
    vol = np.where(phase == GAS, squeeze * DX * DX, DX * DX)
    p_i, p_inf = 23.0, 20.0
    G = (p_i - p_inf) / (Y_S - Y_I)
    p = np.where(phase == LIQUID, p_i - G * (x[:, 1] - Y_I), p_i)
    gh = liquid_boundary(g, vol, W0, LC["sigma0"], LC["g_full"], TAB, DX)
    y = x[:n, 1]
    assert np.array_equal(gh.corrected, phase[:n] == LIQUID)     # every liquid row
    rows = gh.corrected & (y < Y_I + 3 * DX)                     # those with gas in reach
    ratio = {}
    for name, b in (("corrected", gh), ("plain", dataclasses.replace(gh, corrected=None))):
        a = pressure_accel(g, p, np.full(len(x), 1000.0), vol, p_inf, np.full(n, LC["moment"]),
                           ghost=b)
        ratio[name] = a[:, 1] / (G / 1000.0)
    assert np.allclose(ratio["corrected"][rows], 1.0, atol=1e-9 if squeeze < 1 else 3e-3)
    assert np.max(np.abs(ratio["plain"][rows] - 1.0)) > 4e-3


def test_ppe_puts_the_dirichlet_values_at_the_boundaries():
    """The PPE with a rigid (zero) predictor: its solution is the linear profile between p_I at
    y = Y_I and P_inf at y = Y_S, not between the gas particles and the missing rows."""
    x, n, g, phase, orig = slab()
    mid = slice(None)
    vol = np.full(len(x), DX * DX)
    p_i, p_inf = 23.0, 20.0
    p = np.where(phase == GAS, p_i, 0.0)
    row = np.where(phase == LIQUID, orig, -1)
    exact = p_i - (p_i - p_inf) * (x[:n, 1] - Y_I) / (Y_S - Y_I)
    errs = {}
    for mode in ("ghost", "penalty"):
        gh = liquid_boundary(g, vol, W0, LC["sigma0"], LC["g_full"], TAB, DX) \
            if mode == "ghost" else None
        indptr, cols, vals, rhs = assemble_rows(
            g, row, vol, np.zeros_like(x), p, 1000.0, LC["g_full"], p_inf, 1.0,
            np.arange(n), g.phi == LIQUID, ghost=gh)
        sol = spsolve(sp.csr_matrix((vals, cols, indptr), shape=(n, n)).tocsc(), rhs)
        errs[mode] = np.max(np.abs(sol - exact)[mid]) / (p_i - p_inf)
    assert errs["ghost"] < 3e-3         # the second row under the surface: gated (0.24%)
    assert errs["penalty"] > 0.03       # 4.4%


def test_static_slab_force_is_the_over_pressure():
    """The planar scene from rest: the slab's acceleration per (P_B - P_inf)/(rho_L H) is 0.9995
    at dx 0.1 with ghost values (0.970 with the penalty); P_B here is the top gas row's pressure,
    which the ghost mode replaces by the row behind it."""
    from mpi4py import MPI
    from cisph_par import config
    from cisph_par.integrator import Simulation
    out = {}
    for mode in ("ghost", "penalty"):
        cfg = config.load("config/planar_rp_1000.toml", (
            "scene.dx=0.1", "ambient.amplitude=0.0", "phase.gas.c=4.58257569495584",
            "solver.rtol=1e-12", f"solver.boundary={mode}"))
        sim = Simulation(cfg, MPI.COMM_SELF, [])
        n = sim.parts.n_owned
        ph, y = sim.parts.phase[:n], sim.parts.x[:n, 1]
        p_top = sim.parts.p[:n][(ph == GAS) & (y > 2.4)].mean()
        dt = sim.step().dt
        v = sim.parts.v[:n][ph == LIQUID, 1]
        out[mode] = v.mean() / dt / ((p_top - 20.0) / 3500.0)
    assert out["ghost"] == pytest.approx(1.0, abs=4e-3)
    assert out["penalty"] < 0.975


def test_the_liquid_sees_the_gas_row_behind_the_interface_row():
    x, n, g, phase, orig = slab(gas_kind="staggered")
    vol = np.full(len(x), DX * DX)
    # only gas rows are owned here: build the gas's own pair list
    gas = np.flatnonzero(phase == GAS)
    order = np.r_[gas[np.abs(x[gas, 0] - 0.5) < 0.5], np.setdiff1d(np.arange(len(x)), gas)]
    xx, ph = x[order], phase[order]
    ng = int(np.sum(np.abs(x[gas, 0] - 0.5) < 0.5))
    pairs = build_pairs(xx, ng, K.support * H)
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    gg = make_geom(i, j, xx, K, H, ng, ph[i], ph[j])
    p = np.where(ph == GAS, 21.0 + 0.1 * (Y_I - xx[:, 1]), 0.0)      # deeper is higher
    seen = interface_gas_pressure(gg, vol[order], p, DX)
    top = xx[:ng, 1] > Y_I - DX
    assert top.any() and not np.all(top)
    assert np.all(seen[~top] == p[:ng][~top])                       # only the interface row
    # it reads the rows behind it: about 1.5 dx deeper, higher by 0.1 * that
    assert np.all((seen[top] - p[:ng][top] > 0.05 * DX) & (seen[top] - p[:ng][top] < 0.25 * DX))
    flat = interface_gas_pressure(gg, vol[order], np.where(ph == GAS, 21.0, 0.0), DX)
    assert np.allclose(flat, 21.0, rtol=1e-14)                      # uniform stays uniform


def test_curvature_is_carried_to_the_interface():
    R, d = 0.5, np.array([0.02, 0.05, 0.07])
    gas = curvature_at_interface(1.0 / (R - d), d, np.ones(3, bool), 2)
    liq = curvature_at_interface(1.0 / (R + d), d, np.zeros(3, bool), 2)
    assert np.allclose(gas, 1 / R) and np.allclose(liq, 1 / R)
    sph = curvature_at_interface(2.0 / (R - d), d, np.ones(3, bool), 3)
    assert np.allclose(sph, 2 / R)


@pytest.mark.parametrize("name, lo, hi", [("quintic", 0.995, 1.005), ("wendland_c2", 0.95, 0.975)])
def test_density_kernel_follows_a_compression(name, lo, hi):
    """The summed density of a staggered lattice stretched along y: its change per geometric
    change (the gas's stiffness) is 0.9975 with the quintic at the same cut-off, 0.964 with
    Wendland C2 at h = 1.3 dx (physics/gas.py)."""
    from cisph_par.physics.gas import density_kernel
    k, h = density_kernel(name, 2, K.support * H)
    rho = []
    for eps in (-1e-3, 1e-3):
        pts = lattice([-1, -1], [1, 1], DX, "staggered", origin=[-1, -1])
        c = pts[np.argmin(np.sum(pts ** 2, 1))]
        r = np.linalg.norm((pts - c) * [1, 1 + eps], axis=1)
        rho.append(np.sum(k.w(r, h)) * DX * DX)
    response = -(np.log(rho[1]) - np.log(rho[0])) / 2e-3
    assert lo < response < hi


def _flat_interface():
    """Staggered gas under a square liquid, flat interface at ``Y_I``, periodic in x by two
    shifted copies: (x, phase, orig, ng, g, vol), ``orig`` each row's owned original."""
    liq = lattice([0, Y_I], [1.0, Y_S], DX)
    gas = lattice([0, Y_I - 1.2], [1.0, Y_I], DX, "staggered", origin=[0, Y_I - 1.2])
    ng = len(gas)
    base = np.vstack([gas, liq])
    phase0 = np.r_[np.full(ng, GAS), np.full(len(liq), LIQUID)].astype(np.int8)
    x = np.vstack([base, base + [1.0, 0.0], base - [1.0, 0.0]])
    phase = np.tile(phase0, 3)
    orig = np.tile(np.arange(len(base)), 3)
    pairs = build_pairs(x, ng, K.support * H)
    i, j = pairs.i.astype(np.int64), pairs.j.astype(np.int64)
    g = make_geom(i, j, x, K, H, ng, phase[i], phase[j])
    vol = np.full(len(x), DX * DX)
    return x, phase, orig, ng, g, vol


def test_bulk_pressure_replaces_the_band_next_to_the_liquid():
    """``interface_row = "bulk"``: the gas rows with liquid in reach, and the rows next to them,
    take the pressure of the gas behind; deeper rows and a uniform gas are left as they are."""
    from cisph_par.physics.boundary import bulk_gas_pressure
    x, phase, orig, ng, g, vol = _flat_interface()
    calls = []

    def exchange(owned):
        calls.append(1)
        return np.where(orig < ng, owned[np.minimum(orig, ng - 1)], 0.0)

    depth = Y_I - x[:, 1]
    bulk = 21.0
    # lattice artifacts in the four rows next to the liquid, a flat bulk behind them
    p = np.where(phase == GAS, bulk + np.where(depth < 4 * DX, 0.02 * np.cos(depth / DX * 7), 0.0),
                 0.0)
    out = bulk_gas_pressure(g, vol, p, exchange)
    assert len(calls) == 3
    band = depth[:ng] < 3.5 * DX
    assert np.allclose(out[band], bulk, atol=2e-3)   # the band reads the gas behind it
    deep = depth[:ng] > 6 * DX
    assert np.all(out[deep] == p[:ng][deep])          # the rest is left alone
    flat = bulk_gas_pressure(g, vol, np.where(phase == GAS, bulk, 0.0), exchange)
    assert np.allclose(flat, bulk, rtol=1e-14)


@pytest.mark.parametrize("which", ["row", "bulk"])
def test_the_band_sees_a_hydrostatic_gas_at_its_own_pressure(which):
    """Under gravity the gas in hydrostatic balance has ``p = p0 + rho_g g . x``: the interface
    row and the bulk band, which average the gas a few spacings deeper, must carry those
    pressures to their own height and read the exact hydrostatic value; without the body force
    they read the deeper gas's higher pressure."""
    from cisph_par.physics.boundary import bulk_gas_pressure, interface_gas_pressure
    x, phase, orig, ng, g, vol = _flat_interface()
    rho = np.where(phase == GAS, 10.0, 1000.0)
    grav = np.array([0.0, -9.81])

    def exchange(owned):
        return np.where(orig < ng, owned[np.minimum(orig, ng - 1)], 0.0)

    p = np.where(phase == GAS, 21.0 + rho * (x @ grav), 0.0)
    if which == "row":
        seen = lambda body: interface_gas_pressure(g, vol, p, DX, rho=rho, body=body)
    else:
        seen = lambda body: bulk_gas_pressure(g, vol, p, exchange, rho=rho, body=body)
    band = (Y_I - x[:ng, 1]) < 3.5 * DX
    changed = seen(None)[band] != p[:ng][band]
    assert changed.any()                                      # the band is replaced
    np.testing.assert_allclose(seen(grav)[band], p[:ng][band], rtol=0, atol=1e-10)
    off = np.abs(seen(None)[band] - p[:ng][band])[changed]
    assert off.max() > 10.0 * 9.81 * DX                       # a spacing's weight or more
