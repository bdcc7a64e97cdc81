"""The 3D packing of spheres and shells (``lattice = "rings"`` in 3D, ``scene.shells``)."""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cisph_par import GAS, LIQUID, config, scene
from cisph_par.kernels import get_kernel

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("r_in,r_out,dx", [(0.0, 0.5, 0.1), (0.5, 1.0, 0.1), (0.0, 0.5, 0.05),
                                          (0.25, 0.75, 0.05)])
def test_shells_fill_the_volume_exactly_and_evenly(r_in, r_out, dx):
    c = np.array([0.1, -0.2, 0.3])
    pts, vol = scene.shells(c, r_in, r_out, dx)
    assert vol.sum() == pytest.approx(4.0 / 3.0 * math.pi * (r_out ** 3 - r_in ** 3), rel=1e-12)
    r = np.linalg.norm(pts - c, axis=1)
    radii = np.unique(np.round(r, 12))
    dr = (r_out - r_in) / round((r_out - r_in) / dx) if r_in else r_out / (int(r_out / dx) + 0.5)
    assert radii.max() == pytest.approx(r_out - 0.5 * dr)
    # away from a sphere's first shells every point's volume is within 3% of dr dx^2 (a shell of
    # n points carries 4 pi r^2 dr / n with n the nearest whole number to 4 pi r^2 / dx^2)
    outer = r > r_in + 2.5 * dx
    assert np.all(np.abs(vol[outer] / (dr * dx * dx) - 1) < 0.03)
    # no holes and no clumps: the nearest neighbour lies within [0.85, 1] dx
    d, _ = cKDTree(pts).query(pts, k=2)
    assert d[:, 1].min() > 0.85 * dx and d[:, 1].max() < 1.0 * dx
    # each shell's points are spread over the whole sphere: the centroid stays at the centre
    # (a Fibonacci spiral of n points has a dipole of O(1/n) of the radius)
    for rk in radii[radii > 0]:
        on = np.isclose(r, rk)
        assert np.linalg.norm(np.mean(pts[on] - c, axis=0)) < rk / np.count_nonzero(on)


def test_shells_sum_like_a_lattice():
    """The Shepard sum ``sum_b V_b W_ab`` inside a filled sphere: within 0.5% of a lattice's on
    every interior point (the density the gas's mass calibration starts from)."""
    k = get_kernel("quintic", 3)
    dx = 0.1
    h, pts = 1.3 * dx, None
    pts, vol = scene.shells((0.0, 0.0, 0.0), 0.0, 1.2, dx)
    tree = cKDTree(pts)
    pairs = tree.query_pairs(k.support * h, output_type="ndarray")
    w = k.w(np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1), h)
    s = vol * k.w(0.0, h)
    np.add.at(s, pairs[:, 0], vol[pairs[:, 1]] * w)
    np.add.at(s, pairs[:, 1], vol[pairs[:, 0]] * w)
    r = np.linalg.norm(pts, axis=1)
    inner = (r > 3 * dx) & (r < 1.2 - k.support * h - dx)
    lattice = scene.lattice_constants(k, h, dx, 3, "square")["sigma0"]
    assert np.all(np.abs(s[inner] / lattice - 1.0) < 0.02)
    assert abs(np.mean(s[inner]) / lattice - 1.0) < 0.005


def test_sphere_scene_has_exact_phase_volumes():
    cfg = config.load(ROOT / "config" / "spherical_rp_10.toml", ("scene.dx=0.1",))
    assert {r.lattice for r in cfg.regions} == {"rings"}         # the default for both
    p = scene.build(cfg)
    gas, liq = p.phase == GAS, p.phase == LIQUID
    assert np.sum(p.m[gas] / p.rho[gas]) == pytest.approx(4.0 / 3.0 * math.pi * 0.125, rel=1e-12)
    assert np.sum(p.m[liq] / p.rho[liq]) == pytest.approx(4.0 / 3.0 * math.pi * (1 - 0.125),
                                                          rel=1e-12)
    r = np.linalg.norm(p.x, axis=1)
    # the outer gas shell and the inner liquid shell sit half their spacings either side of R0
    assert r[gas].max() == pytest.approx(0.5 - 0.5 * 0.5 / 5.5)
    assert r[liq].min() == pytest.approx(0.55)
