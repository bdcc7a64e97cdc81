"""Regions and shapes -> initial particles on a lattice; walls as layers of fixed particles.

Every region is filled on a lattice of spacing ``dx`` aligned with the domain's lower corner
(cell-centred, so a box of height ``H`` holds exactly ``H/dx`` rows and the initial gas volume
is exact). A later region cuts its shape out of the earlier ones (a bubble inside a liquid
block). The result is the same on every rank: the whole scene is built everywhere, in a fixed
order, and the global id is the position in that order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from . import PHASE_CODES, WALL
from .config import Config, Shape, shape_bounds
from .errors import InputError


@dataclass
class InitialParticles:
    """The whole scene as flat arrays (every rank holds the same)."""

    x: np.ndarray        # (n, dim) positions
    v: np.ndarray        # (n, dim) velocities
    m: np.ndarray        # (n,) masses
    rho: np.ndarray      # (n,) densities
    phase: np.ndarray    # (n,) int8 phase code (LIQUID, GAS, WALL)
    gid: np.ndarray      # (n,) int64 global id
    # per-particle fields some scenes need: "wall_n" (the wall's normal into the fluid),
    # "slip" (1 on free-slip walls), "rho_target" (the gas's stratified density under gravity)
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.m)


def lattice(lower, upper, dx: float, kind: str = "square", origin=None) -> np.ndarray:
    """Cell-centred lattice points in the box [lower, upper], aligned with ``origin``.

    ``staggered`` shifts every other row (along the last axis) by ``dx/2`` in the first axis: a
    hexagonal-like packing with the same density, which the gas needs to stay stable under the
    symmetric pressure gradient (docs/method.md).
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    origin = lower if origin is None else np.asarray(origin, float)
    # index range of cells whose centre lies in [lower, upper)
    k0 = np.ceil((lower - origin) / dx - 0.5 - 1e-9).astype(int)
    k1 = np.floor((upper - origin) / dx - 0.5 - 1e-9).astype(int)
    axes = [origin[d] + (np.arange(k0[d], k1[d] + 1) + 0.5) * dx for d in range(len(lower))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lower))
    if kind == "staggered" and len(lower) > 1:
        row = np.rint((grid[:, -1] - origin[-1]) / dx - 0.5).astype(int)
        grid[:, 0] += 0.5 * dx * (row % 2)
    return grid


def lattice_constants(kernel, h: float, dx: float, dim: int, kind: str) -> dict:
    """Full-support sums on a lattice of ``kind``, centred on one of its points: the moment
    ``m = -(1/d) sum V r W'`` (eq. 6's gradient and eq. 3's Laplacian are ``m`` times the exact
    ones on it), ``g_full = sum V |F|`` (eq. 4's full-support weight) and ``sigma0 = sum V W``
    (self included; the Shepard sum of a full support)."""
    import math
    rc = kernel.support * h
    k = int(math.ceil(rc / dx)) + 2
    pts = lattice([-k * dx] * dim, [k * dx] * dim, dx, kind, origin=[-k * dx] * dim)
    centre = pts[np.argmin(np.sum(pts ** 2, axis=1))]
    rij = centre - pts
    r = np.sqrt(np.sum(rij ** 2, axis=1))
    w, dw = kernel.w_dwdr(r, h)
    vol = dx ** dim
    nz = r > 0
    F = dw[nz] * r[nz] / (r[nz] ** 2 + (0.01 * h) ** 2)
    return {"moment": float(-np.sum(vol * r[nz] * dw[nz]) / dim),
            "g_full": float(np.sum(vol * np.abs(F))), "sigma0": float(vol * np.sum(w))}


def polygon_vertices(path: str) -> np.ndarray:
    """Vertices (k, 2) of a closed polygon read with meshio: ordered line cells or points."""
    import contextlib
    import io

    import meshio
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            mesh = meshio.read(path)
    except (Exception, SystemExit) as exc:  # meshio raises many types, and for some files
        # prints a line and ends the interpreter (SystemExit): turned into one InputError,
        # the user gets the file and the reason
        why = (f"{type(exc).__name__}: {exc}" if not isinstance(exc, SystemExit)
               else (said.getvalue().strip().splitlines() or ["not a mesh meshio reads"])[0])
        raise InputError(f"{path}: cannot read mesh ({why})") from None
    pts = np.asarray(mesh.points, dtype=float)
    if pts.ndim != 2 or pts.shape[0] == 0 or pts.shape[1] < 2:
        raise InputError(f"{path}: cannot read mesh (no 2D points in it)")
    pts = pts[:, :2]
    lines = [c.data for c in mesh.cells if c.type == "line"]
    if lines:
        edges = np.concatenate(lines)
        order = [edges[0, 0]]
        nxt = dict((int(a), int(b)) for a, b in edges)
        while len(order) <= len(edges):
            n = nxt.get(int(order[-1]))
            if n is None or n == order[0]:
                break
            order.append(n)
        pts = pts[np.asarray(order)]
    if len(pts) < 3:
        raise InputError(f"{path}: a polygon needs at least 3 vertices")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{path}: a polygon vertex is not a finite number")
    return pts


def inside(shape: Shape, x: np.ndarray) -> np.ndarray:
    """Boolean mask of points ``x`` (n, dim) inside ``shape``."""
    if shape.type == "box":
        return np.all((x >= np.asarray(shape.lower)) & (x <= np.asarray(shape.upper)), axis=1)
    if shape.type in ("circle", "sphere"):
        s2 = radial_scale(shape, x) ** 2
        return np.sum((x - np.asarray(shape.center)) ** 2, axis=1) <= shape.radius ** 2 * s2
    if shape.type in ("annulus", "shell"):
        r2 = np.sum((x - np.asarray(shape.center)) ** 2, axis=1)
        s2 = radial_scale(shape, x) ** 2          # a perturbed annulus: its inner circle only
        return (r2 >= shape.r_inner ** 2 * s2) & (r2 <= shape.r_outer ** 2)
    if shape.type == "polygon":
        return _in_polygon(polygon_vertices(shape.file), x)
    raise InputError(f"shape.type: unknown shape '{shape.type}'")


def radial_scale(shape: Shape, x: np.ndarray) -> np.ndarray | float:
    """The factor ``s(theta)`` by which a 2D circle's radius (an annulus's inner radius) is
    scaled at the polar angle ``theta`` of each point ``x`` about the centre (1 if round):

        s(theta) = (1 + eps cos(n theta)) / sqrt(1 + eps^2 / 2),   n = mode, eps = amplitude,

    so the boundary is ``r = R s(theta)``, a mode-``n`` deformation of relative amplitude
    ``eps / sqrt(1 + eps^2/2)``. Why the normalisation: the area ``int r^2/2 dtheta`` is
    ``pi R^2 mean(s^2)`` and ``mean(s^2) = 1`` exactly, so a perturbed disc keeps the area
    ``pi R^2`` of the round one at every ``eps`` (an annulus ``pi (r_o^2 - r_i^2)``), and ``R``
    is the area-equivalent radius Lamb's frequency refers to."""
    if shape.amplitude == 0.0:
        return 1.0
    d = x - np.asarray(shape.center)
    th = np.arctan2(d[:, 1], d[:, 0])
    eps = shape.amplitude
    return (1.0 + eps * np.cos(shape.mode * th)) / np.sqrt(1.0 + 0.5 * eps * eps)


def _in_polygon(v: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Even-odd rule; the loop runs over the polygon's edges, not over particles."""
    res = np.zeros(len(x), bool)
    px, py = x[:, 0], x[:, 1]
    for (x1, y1), (x2, y2) in zip(v, np.roll(v, -1, axis=0)):
        crosses = (y1 > py) != (y2 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        res ^= crosses & (px < xint)
    return res


# every ring's point count is a multiple of this, so the packing has 6-fold rotational
# symmetry and seeds no shape mode below 6. Free counts (3, 9, 16, 22, ... in a disc, every ring
# starting at angle 0) seed modes 2 and 3, whose capillary periods at R = 0.5 sit at the
# forcing period and its half, so they ring up (docs/validation.md, "The circular bubble:
# starting in equilibrium")
RING_FOLD = 6


def _ring_radii(r_inner: float, r_outer: float, dx: float) -> tuple[np.ndarray, float]:
    """The rings' radii and their radial spacing ``dr`` (see :func:`rings`)."""
    if r_inner == 0.0:
        # a disc: a centre point and rings at k dr, (K + 1/2) dr = r_outer; rings at
        # (k + 1/2) dr would put fewer than 6 points in the first
        k = max(int(r_outer / dx + 1e-9), 0)     # 1e-9: 0.3/0.1 is 2.9999999999999996
        dr = r_outer / (k + 0.5)
        return dr * np.arange(k + 1), dr
    nr = max(int(round((r_outer - r_inner) / dx)), 1)
    dr = (r_outer - r_inner) / nr
    return r_inner + (np.arange(nr) + 0.5) * dr, dr


def rings(center, r_inner: float, r_outer: float, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Concentric rings filling ``r_inner <= r <= r_outer`` (2D): points and their areas.

    An annulus has ring ``k`` at ``r_k = r_inner + (k + 1/2) dr``, ``dr`` the spacing nearest
    ``dx`` that fits a whole number of rings; a disc has a centre point (area
    ``pi (dr/2)^2``) and rings at ``r_k = k dr``, ``(K + 1/2) dr = r_outer``, ``dr <= dx``.
    Ring ``k`` has ``n_k`` points, the multiple of ``RING_FOLD`` nearest ``2 pi r_k / dx``,
    every other ring turned by half a step (a staggered packing with 6-fold symmetry). Each
    point carries its ring's area ``2 pi r_k dr / n_k``, so the areas add up to the shape's
    exactly and the boundary circles are smooth: a lattice-filled circle's staircase puts its
    interface rows up to ``dx/2`` off the circle, which the curvature and the interface rows'
    densities see (docs/validation.md, "Mixing and roughness").
    """
    radii, dr = _ring_radii(r_inner, r_outer, dx)
    c = np.asarray(center, float)
    pts, area = [], []
    for k, r in enumerate(radii):
        if r == 0.0:
            pts.append(c[None, :])
            area.append(np.array([np.pi * (0.5 * dr) ** 2]))
            continue
        n = RING_FOLD * max(int(round(2.0 * np.pi * r / (RING_FOLD * dx))), 1)
        th = (np.arange(n) + 0.5 * (k % 2)) * (2.0 * np.pi / n)
        pts.append(np.c_[r * np.cos(th), r * np.sin(th)] + c)
        area.append(np.full(n, 2.0 * np.pi * r * dr / n))
    return np.concatenate(pts), np.concatenate(area)


def shells(center, r_inner: float, r_outer: float, dx: float) -> tuple[np.ndarray, np.ndarray]:
    """Concentric spherical shells filling ``r_inner <= r <= r_outer`` (3D): points, volumes.

    The 3D counterpart of :func:`rings`, with the same radii (:func:`_ring_radii`). Shell ``k``
    holds ``n_k = round(4 pi r_k^2 / dx^2)`` points on a Fibonacci spiral (Gonzalez 2010):
    ``z_i = 1 - (2 i + 1) / n_k``, ``phi_i = i phi_g + phi_k``, ``phi_g = pi (3 - sqrt 5)``,
    which gives every point the same share ``4 pi / n_k`` of the sphere's area (equal-height
    zones) at a near-uniform spacing ``dx``. Each point carries its shell's exact volume
    ``4/3 pi ((r_k + dr/2)^3 - (r_k - dr/2)^3) / n_k``, so the volumes add up to the shape's
    exactly and the boundary spheres are smooth. Why not a lattice: a lattice-filled sphere's
    staircase puts its interface rows up to ``dx/2`` off the sphere, which the curvature
    ``2/R`` and the interface rows' densities see (as in 2D). Each shell is turned about the
    axis by ``phi_k = k phi_g`` and every other one flipped in ``z``, so neighbouring shells'
    points do not line up along rays.
    """
    radii, dr = _ring_radii(r_inner, r_outer, dx)
    c = np.asarray(center, float)
    golden = np.pi * (3.0 - np.sqrt(5.0))
    pts, vol = [], []
    for k, r in enumerate(radii):
        lo, hi = max(r - 0.5 * dr, 0.0), r + 0.5 * dr
        v_shell = 4.0 / 3.0 * np.pi * (hi ** 3 - lo ** 3)
        if r == 0.0:
            pts.append(c[None, :])
            vol.append(np.array([v_shell]))
            continue
        n = max(int(round(4.0 * np.pi * r * r / (dx * dx))), 4)
        i = np.arange(n)
        z = (1.0 - (2.0 * i + 1.0) / n) * (1 - 2 * (k % 2))
        rho = np.sqrt(np.maximum(1.0 - z * z, 0.0))
        phi = (i + k) * golden
        pts.append(r * np.c_[rho * np.cos(phi), rho * np.sin(phi), z] + c)
        vol.append(np.full(n, v_shell / n))
    return np.concatenate(pts), np.concatenate(vol)


def _fill_rings(shape: Shape, dim: int, dx: float) -> tuple[np.ndarray, np.ndarray]:
    layers = {2: ("circle", "annulus", rings), 3: ("sphere", "shell", shells)}
    if dim not in layers or shape.type not in layers[dim][:2]:
        raise InputError(f"lattice = \"rings\": only for a 2D circle or annulus or a 3D sphere "
                         f"or shell (got a {dim}D {shape.type})")
    fill = layers[dim][2]
    if shape.type in ("circle", "sphere"):
        pts, area = fill(shape.center, 0.0, shape.radius, dx)
    else:
        pts, area = fill(shape.center, shape.r_inner, shape.r_outer, dx)
    if shape.amplitude == 0.0:
        return pts, area
    return _perturb_rings(shape, pts, area)


def _perturb_rings(shape: Shape, pts: np.ndarray, area: np.ndarray) -> tuple:
    """A ring packing moved radially onto a perturbed shape (:func:`radial_scale`), each
    point's area its ring share times the map's area Jacobian ``(r'/r) dr'/dr``.

    Disc: ``r' = r s(theta)`` (a uniform stretch along each ray; Jacobian ``s^2``). Annulus:
    ``r' = r + a (r_o - r) / (r_o - r_i)``, ``a = r_i (s - 1)``, which moves the inner circle to
    ``r_i s`` and keeps the outer one (Jacobian ``(r'/r)(1 - a / (r_o - r_i))``). Both keep the
    total area exactly: ``r' dr'/dr`` is linear in ``r``, so the ring's midpoint rule is exact
    for it, and on a ring of more than ``2 n`` points the discrete mean over ``theta`` of its
    ``cos(n theta)`` and ``cos^2`` terms equals the continuous one (mode 2: every ring; the
    disc's centre point stays)."""
    c = np.asarray(shape.center, float)
    d = pts - c
    r = np.linalg.norm(d, axis=1)
    s = radial_scale(shape, pts)
    if shape.type == "circle":
        s = np.where(r > 0, s, 1.0)
        return c + d * s[:, None], area * s * s
    a = shape.r_inner * (s - 1.0)
    r_new = r + a * (shape.r_outer - r) / (shape.r_outer - shape.r_inner)
    jac = (r_new / r) * (1.0 - a / (shape.r_outer - shape.r_inner))
    return c + d * (r_new / r)[:, None], area * jac


def _fill(shape: Shape, dim: int, dx: float, kind: str, origin, wrap) -> tuple[np.ndarray, np.ndarray]:
    """Points of a shape's fill and their volumes."""
    if kind == "rings":
        pts, vol = _fill_rings(shape, dim, dx)
        wrap(pts)
        return pts, vol
    lo, up = shape_bounds(shape, dim)
    pts = lattice(lo, up, dx, kind, origin)
    # a staggered row's last point steps onto the periodic seam; wrap it before the inside
    # test, or round-off drops it at some widths
    wrap(pts)
    pts = pts[inside(shape, pts)]
    return pts, np.full(len(pts), dx ** dim)


def build(cfg: Config) -> InitialParticles:
    """Fill every region and wall; later regions cut out earlier ones."""
    dim, dx = cfg.scene.dim, cfg.scene.dx
    origin = np.asarray(cfg.domain.lower, float)
    lo, L = origin, np.asarray(cfg.domain.upper) - origin
    per = np.flatnonzero(cfg.domain.periodic)

    def wrap(x: np.ndarray) -> None:
        for d in per:
            x[:, d] = lo[d] + np.mod(x[:, d] - lo[d], L[d])
    pieces: list = []   # (x, volumes, phase_code, rho, region or wall)
    for reg in cfg.regions:
        pts, vol = _fill(reg.shape, dim, dx, reg.lattice, origin, wrap)
        keep = [~inside(reg.shape, x) for x, *_ in pieces]
        pieces = [(x[k], v[k], *rest) for k, (x, v, *rest) in zip(keep, pieces)]
        pieces.append((pts, vol, PHASE_CODES[reg.phase], cfg.phases[reg.phase].rho, reg))
    for wall in cfg.walls:
        pts, vol = _fill(wall.shape, dim, dx, wall.lattice, origin, wrap)
        # walls take the density of the phase they bound; the gas if there is one
        rho_w = cfg.phases["gas"].rho if "gas" in cfg.phases else cfg.phases["liquid"].rho
        pieces.append((pts, vol, WALL, rho_w, wall))
    xs, vs, ms, rhos, phs, slip = [], [], [], [], [], []
    for x, vol, code, rho, src in pieces:
        v = np.zeros_like(x)
        if code == WALL:
            if src.velocity is not None:
                v += np.asarray(src.velocity)
        else:
            v += np.asarray(src.velocity)
            if src.velocity_gradient is not None:
                v += x @ np.asarray(src.velocity_gradient).T
        rho = np.full(len(x), rho)
        if code == PHASE_CODES["gas"] and cfg.physics.gravity is not None:
            rho = stratified_gas(x, rho, cfg.physics.gravity, cfg.phases["gas"].c)
        xs.append(x), vs.append(v), phs.append(np.full(len(x), code, np.int8))
        ms.append(rho * vol), rhos.append(rho)
        slip.append(np.full(len(x), 1.0 if code == WALL and src.slip == "free-slip" else 0.0))
    x = np.concatenate(xs) if xs else np.zeros((0, dim))
    wrap(x)
    phase = np.concatenate(phs)
    if np.count_nonzero(phase != WALL) == 0:
        raise InputError("region: the scene's regions hold no particles (shapes smaller than dx?)")
    rho = np.concatenate(rhos)
    extra = {}
    if cfg.walls:
        extra["slip"] = np.concatenate(slip)
        extra["wall_n"] = wall_normals(cfg, x, phase == WALL)
    if cfg.physics.gravity is not None:
        extra["rho_target"] = rho.copy()
    return InitialParticles(x=x, v=np.concatenate(vs), m=np.concatenate(ms), rho=rho,
                            phase=phase, gid=np.arange(len(x), dtype=np.int64), extra=extra)


def stratified_gas(x: np.ndarray, rho: np.ndarray, g, c: float) -> np.ndarray:
    """An isothermal gas at rest under gravity ``g``: ``rho = rho_0 exp(g . (x - x_top) / c^2)``,
    ``x_top`` the region's highest point along ``-g``, so ``[phase.gas] rho`` is the density at
    the top of each gas region. Why: ``grad p = rho g`` with ``p = rho c^2`` (eq. 5) is
    hydrostatic balance, so the gas starts at rest; its top is where it meets what lies above
    it (a liquid, a wall), where the scene states its pressure."""
    if len(x) == 0:
        return rho
    gx = x @ np.asarray(g, float)
    return rho * np.exp((gx - gx.min()) / (c * c))


def wall_normals(cfg: Config, x: np.ndarray, is_wall: np.ndarray) -> np.ndarray:
    """Each wall particle's unit normal into the fluid (0 for the others, and for wall points
    beyond a kernel radius of any free space): the W-weighted mean direction to the domain's
    free lattice points (the cell-centred lattice of spacing ``dx`` minus every wall shape).

    Why from the geometry, not from the particles next to it: the liquid's wall rows split
    the pressure's gradient into the wall's normal (the Neumann condition) and its tangent
    (extrapolated), and a normal from the fluid particles tilts wherever they are one-sided,
    at a free surface or an interface meeting the wall."""
    from .kernels import get_kernel
    from .neighbors import build_pairs
    dim, dx = cfg.scene.dim, cfg.scene.dx
    kernel = get_kernel(cfg.scene.kernel, dim)
    h = cfg.scene.h_factor * dx
    lo, up = np.asarray(cfg.domain.lower, float), np.asarray(cfg.domain.upper, float)
    free = lattice(lo, up, dx, "square", lo)
    for wall in cfg.walls:
        free = free[~inside(wall.shape, free)]
    for d in np.flatnonzero(cfg.domain.periodic):     # images across the periodic faces
        shift = np.zeros(dim)
        shift[d] = up[d] - lo[d]
        free = np.concatenate([free, free + shift, free - shift])
    xw = x[is_wall]
    pairs = build_pairs(np.concatenate([xw, free]), len(xw), kernel.support * h)
    sel = pairs.j >= len(xw)
    w = kernel.w(pairs.r[sel], h)
    from .physics.numerics import scatter_sum
    s = scatter_sum(pairs.i[sel], -pairs.rij[sel] * w[:, None], len(xw))  # rij = x_w - x_free
    norm = np.linalg.norm(s, axis=1)
    out = np.zeros((len(x), dim))
    out[is_wall] = np.where(norm[:, None] > 1e-12 * dx, s / np.maximum(norm, 1e-300)[:, None],
                            0.0)
    return out
