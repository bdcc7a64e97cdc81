"""The liquid's area inside its outline (diagnostics.liquid_area) on shapes of known area, and
the surge front (diagnostics ``front``).

The outline is the level set c = 1/2 of the liquid's Shepard sum over sigma0. Its errors
against the shape, each derived below from the kernel (not fitted to a run):

- a flat lattice face: on the mid-plane past the last row, mirror symmetry gives
  ``c = sigma_mid / (2 sigma0)``, ``sigma_mid`` the full-lattice sum there (below sigma0, by
  1.1 to 1.7% in 2D at h = 1.3 dx), so the outline sits ``(1/2 - c) / m0`` inside the face,
  ``m0 = |dc/dn|``, the kernel's integral over the face plane (:func:`flat_offset`: 0.010 to
  0.015 dx in 2D);
- a box's corner rounds off over about a kernel radius: at most the corner's ``rc x rc``
  square less its quarter disc, ``(1 - pi/4) rc^2`` per corner;
- a curve of curvature kappa pulls the outline in by ``kappa M / 2``, ``M`` the kernel's
  second moment along a line (2 h^2 / 7 for Wendland C2): a closed convex 2D outline loses
  ``pi M`` in all; an annulus' inner circle gives back what the outer takes; the next order
  is ``(h / R)^2`` of that;
- the sampling: the ramp across a cell is exact where the outline is straight and c linear;
  c's curvature (``|c''/c'| <~ 1/h``) leaves at most ``s^2 / (8 h)`` per unit outline,
  ``s = dx / 4`` (:func:`ramp_error`).
"""
from functools import lru_cache
from math import pi, sqrt
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import LIQUID, config
from cisph_par.diagnostics import AREA_REFINE, DIAGNOSTICS, liquid_area, measure
from cisph_par.integrator import Simulation

ROOT = Path(__file__).resolve().parent.parent
SPACINGS = (0.1, 0.05)
BOX = {"type": "box", "lower": [0.0, 0.0], "upper": [1.0, 0.5]}
# name -> (shape, lattice, exact area, perimeter, radii of its circles)
SHAPES = {
    "box": (BOX, "square", 0.5, 3.0, ()),
    "circle": ({"type": "circle", "center": [0.0, 0.0], "radius": 0.5}, "rings",
               pi * 0.5 ** 2, 2 * pi * 0.5, (0.5,)),
    "annulus": ({"type": "annulus", "center": [0.0, 0.0], "r_inner": 0.5, "r_outer": 1.0},
                "rings", pi * (1.0 - 0.25), 2 * pi * 1.5, (0.5, 1.0)),
}


def liquid_scene(shape: dict, dx: float, lattice: str = "square", dim: int = 2,
                 lower=None, upper=None, periodic=None) -> Simulation:
    """A scene of one liquid region, nothing else, on one rank."""
    raw = {"scene": {"name": "area", "dim": dim, "dx": dx},
           "domain": {"lower": lower or [-2.0] * dim, "upper": upper or [2.0] * dim,
                      "periodic": periodic or [False] * dim},
           "region": [{"phase": "liquid", "shape": shape, "lattice": lattice}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1000.0}},
           "ambient": {"p0": 0.0}, "time": {"t_end": 1.0, "output_interval": 0.5},
           "output": {"diagnostics": ["conservation"]}}
    return Simulation(config.from_dict(raw), MPI.COMM_SELF, [])


def _radial(sim, power: int) -> float:
    """``int_0^rc W(r) r^power dr`` by the midpoint rule (W is smooth; 1e5 points)."""
    dr = sim.rc / 100000
    r = (np.arange(100000) + 0.5) * dr
    return float(np.sum(sim.kernel.w(r, sim.h) * r ** power) * dr)


def face_slope(sim) -> float:
    """``m0 = |dc/dn|`` on a flat face, c's half-space profile: the kernel's integral over the
    face plane, ``2 int W dr`` (2D) or ``2 pi int W r dr`` (3D), over sigma0."""
    m0 = 2 * _radial(sim, 0) if sim.dim == 2 else 2 * pi * _radial(sim, 1)
    return m0 / sim.lc_liq["sigma0"]


def flat_offset(sim) -> tuple:
    """(least, largest) distance of the outline inside a flat face of the square lattice, over
    the positions along the face (facing a row, between rows): ``(1/2 - c) / m0`` with
    ``c = sigma_mid / (2 sigma0)``."""
    dx, dim = sim.dx, sim.dim
    k = np.arange(-6, 7)
    # the lattice about a point of the mid-plane x_0 = 0: rows at x_0 = (i + 1/2) dx
    axes = [(k + 0.5) * dx] + [k * dx] * (dim - 1)
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    offs = []
    for tau in np.stack(np.meshgrid(*[[0.0, 0.5]] * (dim - 1), indexing="ij"), -1
                        ).reshape(-1, dim - 1):
        y = np.r_[0.0, tau * dx]
        sig = dx ** dim * np.sum(sim.kernel.w(np.linalg.norm(pts - y, axis=1), sim.h))
        offs.append((0.5 - sig / (2 * sim.lc_liq["sigma0"])) / face_slope(sim))
    return min(offs), max(offs)


def line_moment(sim) -> float:
    """``M = int t^2 W dt / int W dt`` along a line through the kernel's centre."""
    return _radial(sim, 2) / _radial(sim, 0)


def ramp_error(sim) -> float:
    """The sampling's error per unit outline, ``s^2 / (8 h)``, ``s = dx / AREA_REFINE``."""
    return (sim.dx / AREA_REFINE) ** 2 / (8 * sim.h)


def bounds(name: str, sim) -> tuple:
    """(least, largest) error of the area for shape ``name`` (module docstring)."""
    _, _, _, perim, radii = SHAPES[name]
    lo_off, hi_off = flat_offset(sim)
    flat = perim * (hi_off + ramp_error(sim))
    curv = pi * line_moment(sim)
    nxt = curv * sum((sim.h / r) ** 2 for r in radii)
    if name == "box":           # four corners, each at most (1 - pi/4) rc^2
        return -(4 * (1 - pi / 4) * sim.rc ** 2 + flat), perim * ramp_error(sim)
    if name == "circle":        # the curvature pull pi M, and the face offset
        return -(curv + nxt + flat), -(curv - nxt) + perim * ramp_error(sim)
    return -(flat + nxt), perim * ramp_error(sim) + nxt     # annulus: the pulls cancel


@lru_cache(maxsize=None)
def area_error(name: str, dx: float) -> float:
    shape, lattice, exact, _, _ = SHAPES[name]
    return liquid_area(liquid_scene(shape, dx, lattice)) - exact


@pytest.mark.parametrize("dx", SPACINGS)
@pytest.mark.parametrize("name", list(SHAPES))
def test_area_of_known_shapes(name, dx):
    shape, lattice, exact, _, _ = SHAPES[name]
    sim = liquid_scene(shape, dx, lattice)
    lo, hi = bounds(name, sim)
    err = area_error(name, dx)
    print(f"{name} dx {dx}: area error {err:+.5f} ({err / exact:+.3%}), bounds [{lo:+.5f}, "
          f"{hi:+.5f}]")
    assert lo <= err <= hi


@pytest.mark.parametrize("name", list(SHAPES))
def test_area_error_falls_with_the_spacing(name):
    """At fixed h/dx and s/dx every term above is O(dx) (face offset, sampling) or O(dx^2)
    (corners, curvature): halving dx divides the error by 2 to 4."""
    coarse, fine = area_error(name, SPACINGS[0]), area_error(name, SPACINGS[1])
    assert abs(fine) <= 0.6 * abs(coarse)


def test_3d_slab_volume():
    """A 3D layer, periodic in x and y: two flat faces, no edges; exercises the periodic
    ghosts and the 3D stencil."""
    sim = liquid_scene({"type": "box", "lower": [0.0, 0.0, 0.0], "upper": [0.6, 0.6, 0.5]},
                       0.1, dim=3, lower=[0.0, 0.0, -0.5], upper=[0.6, 0.6, 1.0],
                       periodic=[True, True, False])
    faces = 2 * 0.6 * 0.6
    err = liquid_area(sim) - 0.6 * 0.6 * 0.5
    assert -faces * (flat_offset(sim)[1] + ramp_error(sim)) <= err <= faces * ramp_error(sim)


def test_planar_scene_liquid_area():
    """planar_rp_1000: the liquid slab 2.5 < y < 6 of width 1 above the gas, periodic in x;
    the gas and the wall do not count."""
    cfg = config.load(ROOT / "config" / "planar_rp_1000.toml", ("scene.dx=0.1",))
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    d = measure(sim, names=("conservation",))
    assert d["liquid_area"] == d["liquid_volume"]
    err = d["liquid_area"] - 3.5
    assert -2 * (flat_offset(sim)[1] + ramp_error(sim)) <= err <= 2 * ramp_error(sim)


def _ellipse_perimeter(a: float, b: float) -> float:
    return pi * (3 * (a + b) - sqrt((3 * a + b) * (a + 3 * b)))       # Ramanujan


@pytest.mark.parametrize("name", ["box", "circle"])
def test_area_follows_a_stretch(name):
    """Positions stretched by 10% in x about the centre, volumes kept: the outline is 10%
    wider, less the pull of the rarefied interior (c = 1/1.1 inside moves the c = 1/2 level
    in by ``delta = 0.05 / m0`` along the whole outline): ratio ``1.1 (1 - P' delta / A')``,
    within half that pull (c is linearised over 5% of its range; the corners change)."""
    shape, lattice, exact, _, _ = SHAPES[name]
    sim = liquid_scene(shape, 0.05, lattice)
    p = sim.parts
    a0 = liquid_area(sim)
    centre = p.x[:p.n_owned].mean(axis=0)
    p.x[:p.n_owned, 0] = centre[0] + 1.1 * (p.x[:p.n_owned, 0] - centre[0])
    sim.rebuild()
    ratio = liquid_area(sim) / a0
    perim = 2 * (1.1 + 0.5) if name == "box" else _ellipse_perimeter(0.55, 0.5)
    pull = perim * (0.05 / face_slope(sim)) / (1.1 * exact)
    assert abs(ratio - 1.1 * (1 - pull)) <= 0.5 * 1.1 * pull


def _translated_areas(sim, shifts: np.ndarray, moving: np.ndarray) -> np.ndarray:
    x0 = sim.parts.x.copy()
    out = []
    for d in shifts:
        sim.parts.x[:] = x0
        sim.parts.x[moving] += d
        out.append(liquid_area(sim))
    sim.parts.x[:] = x0
    return np.array(out)


@pytest.mark.parametrize("name", ["box", "circle"])
def test_area_is_unchanged_by_a_free_fall(name):
    """A rigid translation: by whole samples the sampled set moves with the grid (equal to
    round-off); by any other amount two values differ by at most twice the sampling error,
    ``2 P s^2 / (8 h)`` (a plain count of c >= 1/2 jumps by a row of samples: 2% for the box)."""
    shape, lattice, exact, perim, _ = SHAPES[name]
    sim = liquid_scene(shape, 0.05, lattice)
    s = sim.dx / AREA_REFINE
    liq = sim.parts.phase == LIQUID
    a0 = liquid_area(sim)
    whole = _translated_areas(sim, s * np.array([[3, -7], [-11, 5]]), liq)
    assert np.allclose(whole, a0, rtol=1e-12, atol=0)
    fall = _translated_areas(sim, np.outer(np.arange(1, 13) / 13, [0.37 * sim.dx, -1.9 * sim.dx]),
                             liq)
    assert np.max(np.abs(fall - a0)) <= 2 * perim * ramp_error(sim)


def test_planar_slab_is_unchanged_by_a_free_fall():
    cfg = config.load(ROOT / "config" / "planar_rp_1000.toml", ("scene.dx=0.1",))
    sim = Simulation(cfg, MPI.COMM_SELF, [])
    liq = sim.parts.phase == LIQUID             # owned and their periodic ghosts alike
    a0 = liquid_area(sim)
    fall = _translated_areas(sim, np.outer(np.arange(1, 13) / 13, [0.0, 0.83 * sim.dx]), liq)
    assert np.max(np.abs(fall - a0)) <= 2 * 2.0 * ramp_error(sim)


def test_front_of_a_box():
    sim = liquid_scene(BOX, 0.1)
    d = measure(sim, names=("front",))
    assert set(d) == set(DIAGNOSTICS["front"][1])
    assert d["front_x"] == pytest.approx(1.0, abs=1e-12)
    assert d["front_height"] == pytest.approx(0.5, abs=1e-12)


def test_conservation_columns():
    """The runner writes the table's columns; it makes liquid_volume_drift from
    liquid_volume, which is the area."""
    cols = DIAGNOSTICS["conservation"][1]
    assert "liquid_volume_drift" in cols and "liquid_area" in cols
    d = measure(liquid_scene(BOX, 0.1), names=("conservation",))
    assert d["liquid_volume"] == d["liquid_area"] > 0
