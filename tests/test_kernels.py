"""Kernels: normalisation, derivative, support, registry."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from cisph_par.kernels import KERNELS, get_kernel

NAMES = sorted(KERNELS)
SURFACE = {1: lambda r: 2.0, 2: lambda r: 2.0 * math.pi * r, 3: lambda r: 4.0 * math.pi * r * r}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("h", [1.0, 0.037])
def test_kernel_integrates_to_one(name, dim, h):
    k = get_kernel(name, dim)
    # Integrate piece by piece between the spline knots (q = 1, 2, 3) for full accuracy.
    knots = [0.0] + [q * h for q in range(1, int(k.support) + 1)]
    total = sum(quad(lambda r: float(k.w(r, h)) * SURFACE[dim](r), a, b,
                     epsabs=1e-13, epsrel=1e-12)[0] for a, b in zip(knots[:-1], knots[1:]))
    assert total == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_dwdr_matches_central_differences(name, dim):
    k = get_kernel(name, dim)
    h = 0.7
    r = np.linspace(0.0, k.support * h * 1.1, 1001)[1:]
    r = r[np.all(np.abs(r[:, None] / h - np.arange(1, 4)) > 1e-3, axis=1)]  # avoid knots
    step = 1e-6 * h
    fd = (k.w(r + step, h) - k.w(r - step, h)) / (2 * step)
    scale = np.abs(k.dwdr(r, h)).max()
    assert np.max(np.abs(fd - k.dwdr(r, h))) < 1e-6 * scale


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_support_sign_and_shape(name, dim):
    k = get_kernel(name, dim)
    h = 1.3
    rc = k.support * h
    assert k.cutoff(h) == rc
    r = np.linspace(0.0, 1.5 * rc, 300).reshape(3, -1)  # any shape is kept
    w, dw = k.w(r, h), k.dwdr(r, h)
    assert w.shape == r.shape and dw.shape == r.shape
    assert np.all(w[r >= rc] == 0.0) and np.all(dw[r >= rc] == 0.0)
    assert np.all(w[r < rc] > 0.0) and np.all(dw <= 0.0)
    assert float(k.dwdr(0.0, h)) == 0.0 and float(k.w(0.0, h)) > 0.0
    w2, dw2 = k.w_dwdr(r, h)
    np.testing.assert_allclose(w2, w, rtol=1e-14, atol=0)
    np.testing.assert_allclose(dw2, dw, rtol=1e-14, atol=1e-300)


def test_known_values():
    # Peak values sigma_d / h^d f(0): Wendland f(0) = 1, cubic f(0) = 1, quintic f(0) = 66.
    assert float(get_kernel("wendland_c2", 2).w(0.0, 1.0)) == pytest.approx(7 / (4 * math.pi))
    assert float(get_kernel("wendland_c2", 3).w(0.0, 2.0)) == pytest.approx(21 / (16 * math.pi) / 8)
    assert float(get_kernel("cubic", 2).w(0.0, 1.0)) == pytest.approx(10 / (7 * math.pi))
    assert float(get_kernel("quintic", 3).w(0.0, 1.0)) == pytest.approx(66 / (120 * math.pi))
    assert get_kernel("quintic", 2).support == 3.0
    assert get_kernel("cubic", 3).support == 2.0


def test_get_kernel_errors():
    with pytest.raises(ValueError, match="cubic, quintic, wendland_c2"):
        get_kernel("gaussian", 2)
    with pytest.raises(ValueError, match="dim"):
        get_kernel("cubic", 4)
