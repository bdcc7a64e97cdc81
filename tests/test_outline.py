"""A body's outline (outline.body_outline) and the shape diagnostics built on it
(diagnostics "rising" and "drop"): the contour length on fields of known contour, and the
area, circularity and deformation of particle bodies of known shape."""
import math

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, config
from cisph_par.diagnostics import measure
from cisph_par.integrator import Simulation
from cisph_par.outline import _contour_length, body_outline


def _circle_field(R: float, s: float, n: int) -> np.ndarray:
    """c = 1/2 + (R - r) / (4 s) on an n x n grid of spacing s centred on the origin."""
    u = (np.arange(n) - (n - 1) / 2) * s
    r = np.hypot(*np.meshgrid(u, u, indexing="ij"))
    return 0.5 + (R - r) / (4 * s)


@pytest.mark.parametrize("R", [0.3, 1.0])
def test_contour_length_of_a_circle(R):
    """Marching squares on a circle's level set: the polygon through the edge cuts, inscribed
    to O(s^2 / R) per unit length."""
    s = 0.01
    c = _circle_field(R, s, int(2.6 * R / s))
    length = _contour_length(c, np.array([s, s]))
    assert length == pytest.approx(2 * math.pi * R, rel=(s / R) ** 2)


def test_contour_length_of_a_line_and_a_saddle():
    s = np.array([0.1, 0.2])
    x, y = np.meshgrid(np.arange(12) * s[0], np.arange(9) * s[1], indexing="ij")
    # a straight outline at 40 degrees across the interior cells
    c = 0.5 + (np.sin(0.7) * (x - 0.5) - np.cos(0.7) * (y - 0.7))
    inner = c[1:-1, 1:-1]
    assert inner.min() < 0.5 < inner.max()
    # where it runs within the interior cells, the line's length there: the cells from
    # sample 1 to sample -1 along each axis, i.e. x in [0.1, 1.1], y in [0.2, 1.6]
    t = np.linspace(-5, 5, 200001)
    px, py = 0.5 + np.cos(0.7) * t, 0.7 + np.sin(0.7) * t
    keep = (px >= 0.1) & (px <= 1.1) & (py >= 0.2) & (py <= 1.6)
    exact = float(np.ptp(t[keep]))
    assert _contour_length(c, s) == pytest.approx(exact, rel=1e-4)
    # one saddle cell: two corners in, two out, diagonally; the centre decides the pairing
    sad = np.zeros((4, 4))
    sad[1, 1] = sad[2, 2] = 1.0                 # in (c = 1), the other two out (c = 0)
    length = _contour_length(sad, np.array([1.0, 1.0]))
    # the cells whose lower corner is interior (samples 1..2 per axis): cell (1, 1) is the
    # saddle; its mean 0.5 counts as in, so the in corners join and two segments cut off the
    # out corners, sqrt(2)/2 each; cells (2, 1), (1, 2), (2, 2) each have one in corner,
    # cut off by a segment of sqrt(2)/2
    cells = 5 * math.sqrt(0.5)
    assert length == pytest.approx(cells, rel=1e-12)


def _bubble(dx: float) -> Simulation:
    """The rising bubble's scene at t = 0 (a ring-packed gas circle R = 0.25 in liquid)."""
    cfg = config.load("config/rising_bubble_tc1.toml",
                      (f"scene.dx={dx}", "time.settle=0"))
    return Simulation(cfg, MPI.COMM_SELF, [])


def _stretch(sim: Simulation, k: float) -> None:
    """Map every particle about (0.5, 0.5) by (x, y) -> (k x, y / k): the circle becomes an
    ellipse of the same area, semi-axes k R and R / k."""
    d = sim.parts.x - 0.5
    sim.parts.x[:, 0] = 0.5 + k * d[:, 0]
    sim.parts.x[:, 1] = 0.5 + d[:, 1] / k


def _ellipse_circularity(a: float, b: float) -> float:
    perimeter = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))   # Ramanujan
    return 2 * math.pi * math.sqrt(a * b) / perimeter


def test_circle_and_ellipse_shapes():
    """A ring-packed circle reads circularity 1 and no deformation; stretched to an ellipse
    of semi-axes 1.25 R and R / 1.25, the circularity of the ellipse, and the deformation
    (a^2 - b^2) / (a^2 + b^2) of its second moments. The outline lies about (2/7) h^2 kappa
    inside the curve (diagnostics' docstring) on both the area and the perimeter, so their
    ratio errs at second order in h kappa: it falls with dx."""
    errs = []
    for dx in (0.05, 0.025):
        sim = _bubble(dx)
        d = measure(sim, names=("rising",))
        assert d["circularity"] == pytest.approx(1.0, abs=1e-3)
        assert abs(d["deformation"]) < 1e-6
        assert d["centroid_x"] == pytest.approx(0.5, abs=1e-12)
        assert d["centroid_y"] == pytest.approx(0.5, abs=1e-3 * dx)
        assert d["rise_velocity"] == 0.0
        area, perimeter = body_outline(sim, GAS)
        assert area == pytest.approx(math.pi * 0.25 ** 2, rel=3 * (sim.h / 0.25) ** 2)
        _stretch(sim, 1.25)
        d = measure(sim, names=("rising",))
        a, b = 0.25 * 1.25, 0.25 / 1.25
        assert d["deformation"] == pytest.approx((a * a - b * b) / (a * a + b * b), rel=1e-3)
        errs.append(abs(d["circularity"] / _ellipse_circularity(a, b) - 1))
    assert errs[1] < errs[0] and errs[1] < 1e-3
