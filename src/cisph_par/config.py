"""Scene files: TOML -> frozen dataclasses, every key checked.

A scene file is read once on every rank (the same bytes, so the same result), checked in full,
and turned into :class:`Config`. Any problem raises :class:`~cisph_par.errors.InputError` with a
one-line message that names the key (``scene.dx: must be > 0, got -0.1``). Config strings are
never evaluated: a value is either a TOML literal or, for ``--set``, parsed as a TOML literal.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from .errors import InputError
from .config_check import (_Table, _bad_list, _bool, _float, _float_or_inf, _int,  # noqa: F401
                           _known, _nonneg, _one_of, _positive, _show, _str, _strings, _tname,
                           _vec)
from .config_text import apply_override, dumps, parse_value  # noqa: F401 (public here too)

KERNELS = ("wendland_c2", "cubic", "quintic")
PHASE_MODELS = {"liquid": ("incompressible",), "gas": ("isothermal",)}
REFERENCE_MODELS = ("none", "rp_planar", "rp_circular", "rp_spherical", "rp_spherical_shell")
SHAPE_KEYS = {
    "box": ("lower", "upper"),
    "circle": ("center", "radius"),
    "sphere": ("center", "radius"),
    "annulus": ("center", "r_inner", "r_outer"),
    "shell": ("center", "r_inner", "r_outer"),
    "polygon": ("file",),
}
LATTICES = ("auto", "square", "staggered", "rings")
# [phase.X] viscous_form, per phase (physics/viscosity.py): the F_ab Laplacian, the liquid's
# stress divergence, the gas's Laplacian less its linear part
VISCOUS_FORMS = {"liquid": ("laplacian", "stress"), "gas": ("laplacian", "corrected")}
RING_SHAPES = ("circle", "annulus", "sphere", "shell")   # "rings": shells in 3D
WALL_SLIP = ("no-slip", "free-slip")

# The defaults each method gives the keys a scene leaves out. "ci-sph" is the method the
# validation found best (docs/method.md, docs/validation.md); "paper" is the method as printed
# in Nair & Tomar (2019), kept for comparison: penalty boundary, CSF surface tension, summation
# density with the scene's kernel, no relaxation, an inviscid gas, square lattices.
METHODS = {
    "ci-sph": {"boundary": "ghost", "interface_row": "bulk", "relaxation_time": 1.0,
               "divergence_time": None, "divergence": "plain",
               "st_model": "jump", "gas_nu": 1e-2, "calibrate_mass": True,
               "density_kernel": "quintic", "lattice": "auto"},
    "paper": {"boundary": "penalty", "interface_row": "seen", "relaxation_time": math.inf,
              "divergence_time": 0.0, "divergence": "plain",
              "st_model": "csf", "gas_nu": 0.0, "calibrate_mass": False,
              "density_kernel": "scene", "lattice": "square"},
}


def auto_lattice(phase: str, shape_type: str, dim: int) -> str:
    """The lattice ``lattice = "auto"`` picks: concentric rings for a 2D circle or annulus, and
    concentric shells for a 3D sphere or shell (smooth boundary circles and spheres, each point
    its exact share of the area or volume), staggered for any other gas
    shape (a square gas lattice is unstable under the symmetric eq. 1 at h = 1.3 dx), square
    otherwise (the liquid's boundary tables are made on it)."""
    if shape_type in RING_SHAPES:
        return "rings"
    return "staggered" if phase == "gas" else "square"


@dataclass(frozen=True)
class Shape:
    type: str
    lower: Optional[tuple] = None
    upper: Optional[tuple] = None
    center: Optional[tuple] = None
    radius: Optional[float] = None
    r_inner: Optional[float] = None
    r_outer: Optional[float] = None
    file: Optional[str] = None
    mode: int = 0           # circle (annulus: its inner circle) r = R (1 + amplitude
    amplitude: float = 0.0  # cos(mode theta)) / norm (scene.radial_scale); 0: round


@dataclass(frozen=True)
class SceneSec:
    name: str
    dim: int
    dx: float
    kernel: str = "wendland_c2"
    h_factor: float = 1.3
    method: str = "ci-sph"


@dataclass(frozen=True)
class Domain:
    lower: tuple
    upper: tuple
    periodic: tuple


@dataclass(frozen=True)
class Region:
    phase: str
    shape: Shape
    velocity: tuple
    velocity_gradient: Optional[tuple] = None   # G (dim x dim), u = G x
    lattice: str = "square"     # resolved: never "auto" here (auto_lattice)


@dataclass(frozen=True)
class Wall:
    shape: Shape
    lattice: str = "square"
    slip: str = "no-slip"               # "no-slip" or "free-slip", for both phases
    velocity: Optional[tuple] = None    # a prescribed constant velocity (None: at rest)


@dataclass(frozen=True)
class Phase:
    name: str
    model: str
    rho: float
    c: Optional[float] = None
    nu: float = 0.0
    density_kernel: str = "quintic"    # gas only: the summation's kernel, or "scene"
    calibrate_mass: bool = True         # gas only: masses that make the initial density rho
    viscous_form: str = "laplacian"     # VISCOUS_FORMS: the liquid's and the gas's choices


@dataclass(frozen=True)
class Ambient:
    p0: float
    amplitude: float = 0.0
    period: float = math.inf
    form: str = "sine"                  # or "step": p0 up to t_step, then p1 (physics/ambient.py)
    p1: Optional[float] = None
    t_step: float = 0.0


@dataclass(frozen=True)
class TimeSec:
    t_end: float
    cfl: float = 0.25
    acoustic_cfl: Optional[float] = None     # the gas's acoustic limit; None: cfl
    substeps: int = 1        # most gas sub-steps per liquid step (integrator, multi-rate)
    output_interval: float = 1.0
    dt_max: float = math.inf
    dt_min: float = 1e-9
    settle: float = 0.0      # gas settling before t = 0, the liquid held (Simulation.settle)


@dataclass(frozen=True)
class Reference:
    model: str = "none"
    R0: Optional[float] = None
    R_inf: Optional[float] = None
    P_B0: Optional[float] = None
    window: Optional[tuple] = None
    tolerance: Optional[float] = None   # run/validate exit 4 when e_R or e_P exceeds it


@dataclass(frozen=True)
class Solver:
    ksp_type: str = "bcgs"
    pc_type: str = "gamg"
    rtol: float = 1e-8
    atol: float = 1e-50
    max_it: int = 1000
    relaxation_time: float = 1.0         # number-density relaxation of the liquid
    divergence_time: Optional[float] = None   # u^n's divergence removed over this time, not
                                         # at every step; None: by dimension
                                         # (physics/phases.py, divergence_time)
    divergence: str = "plain"            # the PPE's divergence: "plain" or "corrected"
                                         # (physics/ppe_rows.py, divergence_correction)
    boundary: str = "ghost"              # liquid boundary values: "ghost" or "penalty"
    interface_row: str = "bulk"          # ghost: the gas interface row's pressure replaced
                                         # in what the liquid sees ("seen"), in every use
                                         # ("pressure"), or that and the liquid sees the
                                         # band next to it at the bulk's pressure ("bulk")


@dataclass(frozen=True)
class SurfaceTension:
    sigma: float
    model: str = "jump"
    # the |n|-weighted average of the curvature (surface_tension.smooth_curvature); "auto":
    # on for the body-force models, off for "jump", which carries each row's own estimate to
    # the interface point; the average already centres it there, so smoothing and carrying
    # both make the jump low (docs/validation.md, "Smoothing the jump model's curvature")
    smooth: str = "auto"

    @property
    def smoothing(self) -> bool:
        return self.smooth == "on" or (self.smooth == "auto" and self.model != "jump")


@dataclass(frozen=True)
class Shifting:
    coeff: float = 0.05          # D = coeff h^2 per call
    interval: int = 1            # steps between calls
    max_frac: float = 0.1        # cap per call, in dx


@dataclass(frozen=True)
class Output:
    fields: tuple = ("x", "v", "p", "rho", "phase", "gid")
    interval: Optional[float] = None
    checkpoint_interval: Optional[float] = None
    diagnostics: tuple = ("bubble", "conservation")   # series.csv groups (diagnostics.py)


@dataclass(frozen=True)
class Physics:
    gravity: Optional[tuple] = None
    # the viscous term also between gas and liquid, with the pair's harmonic-mean viscosity
    interface_viscosity: bool = False


@dataclass(frozen=True)
class Config:
    scene: SceneSec
    domain: Domain
    regions: tuple
    walls: tuple
    phases: dict
    ambient: Ambient
    time: TimeSec
    reference: Reference
    solver: Solver
    output: Output
    physics: Physics
    surface_tension: Optional[SurfaceTension] = None
    shifting: Optional[Shifting] = None
    source: str = "<memory>"
    raw: dict = field(default_factory=dict, compare=False, repr=False)


# ----------------------------------------------------------------------------- sections
def _shape(data: Any, path: str, dim: int, base: Path) -> Shape:
    t = _Table(data, path)
    kind = t.take("type", _str, check=_one_of(tuple(SHAPE_KEYS)))
    if kind in ("circle", "annulus", "polygon") and dim != 2:
        raise InputError(f"{path}.type: shape '{kind}' needs dim = 2, the scene has dim = {dim}")
    if kind in ("sphere", "shell") and dim != 3:
        raise InputError(f"{path}.type: shape '{kind}' needs dim = 3, the scene has dim = {dim}")
    vals: dict = {}
    for key in SHAPE_KEYS[kind]:
        if key in ("lower", "upper", "center"):
            vals[key] = t.take(key, _vec(dim))
        elif key == "file":
            fname = t.take(key, _str)
            p = (base / fname) if not Path(fname).is_absolute() else Path(fname)
            if not p.is_file():
                raise InputError(f"{path}.file: mesh file '{fname}' does not exist")
            from .scene import polygon_vertices
            try:
                polygon_vertices(str(p))
            except InputError as exc:
                raise InputError(f"{path}.file: {exc}") from None
            vals[key] = str(p)
        else:
            vals[key] = t.take(key, _float, check=_positive)
    if kind in ("circle", "annulus"):       # an optional mode-n perturbation, |eps| <= 0.5
        vals["mode"] = t.take("mode", _int, 0, lambda v: None if v >= 2 else "must be >= 2")
        vals["amplitude"] = t.take("amplitude", _float, 0.0,
                                   lambda v: None if abs(v) <= 0.5 else "must lie in [-0.5, 0.5]")
        if vals["amplitude"] != 0.0 and vals["mode"] == 0:
            raise InputError(f"{path}.mode: required with an amplitude (r = R (1 + a cos n theta))")
    t.done()
    if kind == "box" and any(lo >= up for lo, up in zip(vals["lower"], vals["upper"])):
        raise InputError(f"{path}: lower must be below upper in every direction")
    eps = vals.get("amplitude", 0.0)
    if kind in ("annulus", "shell") and vals["r_inner"] * _scale_max(eps) >= vals["r_outer"]:
        raise InputError(f"{path}: r_inner must be smaller than r_outer"
                         + (" (r_inner perturbed, at its largest)" if eps else ""))
    return Shape(type=kind, **vals)


def _scale_max(eps: float) -> float:
    """The largest ``s(theta)`` of a mode-n perturbation (scene.radial_scale)."""
    return (1.0 + abs(eps)) / math.sqrt(1.0 + 0.5 * eps * eps)


def shape_bounds(s: Shape, dim: int) -> tuple:
    """Axis-aligned bounding box (lower, upper) of a shape; polygons read their mesh."""
    if s.type == "box":
        return s.lower, s.upper
    if s.type == "polygon":
        from .scene import polygon_vertices
        v = polygon_vertices(s.file)
        return tuple(v.min(axis=0)), tuple(v.max(axis=0))
    r = s.radius * _scale_max(s.amplitude) if s.radius is not None else s.r_outer
    return tuple(c - r for c in s.center), tuple(c + r for c in s.center)


def _scene(raw: dict, base: Path) -> tuple:
    s = _Table(raw.get("scene", ...) if "scene" in raw else _missing("scene"), "scene")
    scene = SceneSec(
        name=s.take("name", _str, check=_plain_name),
        dim=s.take("dim", _int, check=_one_of((2, 3))),
        dx=s.take("dx", _float, check=_positive),
        kernel=s.take("kernel", _str, "wendland_c2", _one_of(KERNELS)),
        h_factor=s.take("h_factor", _float, 1.3,
                        lambda v: None if 0.5 <= v <= 4 else "must lie in [0.5, 4]"),
        method=s.take("method", _str, "ci-sph", _one_of(tuple(METHODS))))
    s.done()
    dim = scene.dim
    d = _Table(raw["domain"] if "domain" in raw else _missing("domain"), "domain")
    lower = d.take("lower", _vec(dim))
    upper = d.take("upper", _vec(dim))
    periodic = d.take("periodic", _vec(dim, _bool), (False,) * dim)
    d.done()
    if any(lo >= up for lo, up in zip(lower, upper)):
        raise InputError("domain: lower must be below upper in every direction")
    return scene, Domain(lower, upper, periodic)


MAX_PARTICLES = 1e8


def _check_size(scene: SceneSec, regions: tuple, walls: tuple) -> None:
    """Refuse a spacing that would make more particles than any machine holds (bounding boxes
    over-estimate, which is fine for a bound)."""
    total = 0.0
    for item in regions + walls:
        lo, up = shape_bounds(item.shape, scene.dim)
        try:
            total += math.prod((u - l) / scene.dx + 1 for l, u in zip(lo, up))
        except OverflowError:       # a spacing or extent near the float range's ends
            total = math.inf
    if not total <= MAX_PARTICLES:
        raise InputError(f"scene.dx: {scene.dx:g} would make about {total:.3g} particles "
                         f"(at most {MAX_PARTICLES:.0e})")


def _plain_name(v: str):
    """``scene.name`` becomes ``runs/<name>``: a single plain path component."""
    if (not v or v.startswith(".") or ".." in v or "/" in v or "\\" in v
            or any(ord(c) < 0x20 or 0x7f <= ord(c) < 0xa0 for c in v)):
        return ("must be a plain name (it names the run directory runs/<name>): not empty, no "
                "'/' or '\\', no '..', no leading '.', no control characters")
    return None


def _missing(key: str):
    raise InputError(f"{key}: required table is missing")


def _phases(raw: dict, preset: dict) -> dict:
    if "phase" not in raw:
        _missing("phase")
    tab = _Table(raw["phase"], "phase")
    out = {}
    for name in tab.data:
        tab.seen.add(name)
        if name not in PHASE_MODELS:
            raise InputError(f"phase.{name}: unknown phase, must be one of liquid, gas")
        p = _Table(tab.data[name], f"phase.{name}")
        model = p.take("model", _str, check=_one_of(PHASE_MODELS[name]))
        rho = p.take("rho", _float, check=_positive)
        c = p.take("c", _float, check=_positive) if model == "isothermal" else None
        nu = p.take("nu", _float, preset["gas_nu"] if name == "gas" else 0.0, _nonneg)
        dk = p.take("density_kernel", _str, preset["density_kernel"],
                    _one_of(("quintic", "wendland_c2", "cubic", "scene"))) if name == "gas" \
            else "scene"
        cal = p.take("calibrate_mass", _bool, preset["calibrate_mass"]) if name == "gas" \
            else False
        form = p.take("viscous_form", _str, "laplacian", _one_of(VISCOUS_FORMS[name])) \
            if name in VISCOUS_FORMS else "laplacian"
        p.done()
        out[name] = Phase(name, model, rho, c, nu, dk, cal, form)
    return out


def _regions(raw: dict, dim: int, domain: Domain, phases: dict, base: Path,
             preset: dict) -> tuple:
    items = raw.get("region", [])
    if not isinstance(items, list):
        raise InputError("region: must be an array of tables ([[region]])")
    out = []
    for k, item in enumerate(items):
        path = f"region[{k}]"
        t = _Table(item, path)
        phase = t.take("phase", _str, check=_one_of(tuple(phases) or ("<no phases>",)))
        shape = _shape(t.take("shape", lambda v, n: v), f"{path}.shape", dim, base)
        vel = t.take("velocity", _vec(dim), (0.0,) * dim)
        grad = t.take("velocity_gradient", _vec(dim, _vec(dim)), None)
        lattice = t.take("lattice", _str, preset["lattice"], _one_of(LATTICES))
        t.done()
        if lattice == "auto":
            lattice = auto_lattice(phase, shape.type, dim)
        if lattice == "rings" and shape.type not in RING_SHAPES:
            raise InputError(f"{path}.lattice: 'rings' fills a circle, annulus, sphere or shell "
                             f"only, not a {shape.type}")
        _inside_domain(shape, dim, domain, path, "region")
        out.append(Region(phase, shape, vel, grad, lattice))
    return tuple(out)


def _inside_domain(shape: Shape, dim: int, domain: Domain, path: str, what: str) -> None:
    """InputError unless the shape's bounding box lies in the domain (to round-off)."""
    lo, up = shape_bounds(shape, dim)
    eps = 1e-9 * max(abs(u - l) for l, u in zip(domain.lower, domain.upper))
    if any(a < dl - eps or b > du + eps
           for a, b, dl, du in zip(lo, up, domain.lower, domain.upper)):
        raise InputError(f"{path}.shape: {what} lies (partly) outside the domain "
                         f"{list(domain.lower)}..{list(domain.upper)}")


def _walls(raw: dict, dim: int, base: Path, domain: Domain) -> tuple:
    items = raw.get("wall", [])
    if not isinstance(items, list):
        raise InputError("wall: must be an array of tables ([[wall]])")
    out = []
    for k, item in enumerate(items):
        t = _Table(item, f"wall[{k}]")
        shape = _shape(t.take("shape", lambda v, n: v), f"wall[{k}].shape", dim, base)
        lattice = t.take("lattice", _str, "square", _one_of(LATTICES))
        slip = t.take("slip", _str, "no-slip", _one_of(WALL_SLIP))
        vel = t.take("velocity", _vec(dim), None)
        t.done()
        if lattice == "rings" and shape.type not in RING_SHAPES:
            raise InputError(f"wall[{k}].lattice: 'rings' fills a circle, annulus, sphere or "
                             f"shell only, not a {shape.type}")
        _inside_domain(shape, dim, domain, f"wall[{k}]", "wall")
        moving = vel is not None and any(c != 0.0 for c in vel)
        out.append(Wall(shape, "square" if lattice == "auto" else lattice, slip,
                        tuple(vel) if moving else None))
    return tuple(out)


def _section(raw: dict, key: str, cls, spec: dict, required: bool = False):
    """Generic flat section: spec maps key -> (kind, default, check)."""
    if key not in raw:
        if required:
            _missing(key)
        return None
    t = _Table(raw[key], key)
    vals = {k: t.take(k, kind, default, check) for k, (kind, default, check) in spec.items()}
    t.done()
    return cls(**vals)


def _window(v: Any, name: str) -> tuple:
    w = _vec(2)(v, name)
    if not w[0] < w[1]:
        raise InputError(f"{name}: must be [t0, t1] with t0 < t1, got {_show(v)}")
    return w


AMBIENT_FORMS = ("sine", "step")
_FORM_KEYS = {"sine": ("amplitude", "period"), "step": ("p1", "t_step")}


def _ambient(raw: dict) -> Ambient:
    """``[ambient]``: ``form = "sine"`` (the default; ``p0``, ``amplitude``, ``period``) or
    ``"step"`` (``p0``, ``p1``, ``t_step``). A key of the other form is refused, not ignored;
    a step's levels are pressures (``>= 0``) and its time ``>= 0`` (the gas settles at ``p0``
    before ``t = 0``)."""
    data = raw.get("ambient")
    form = data.get("form", "sine") if isinstance(data, dict) else None
    other = {"sine": "step", "step": "sine"}.get(form) if isinstance(form, str) else None
    wrong = [k for k in _FORM_KEYS[other] if k in data] if other else []
    if wrong:
        raise InputError(f"ambient.{wrong[0]}: a key of ambient.form = '{other}', not of '{form}'")
    kind = {"form": (_str, "sine", _one_of(AMBIENT_FORMS))}
    if form == "step":
        return _section(raw, "ambient", Ambient, {**kind, "p0": (_float, ..., _nonneg),
                        "p1": (_float, ..., _nonneg), "t_step": (_float, 0.0, _nonneg)}, required=True)
    amb = _section(raw, "ambient", Ambient, {**kind, "p0": (_float, ..., None), "amplitude": (
        _float, 0.0, None), "period": (_float_or_inf, math.inf, _positive)}, required=True)
    if amb.amplitude != 0.0 and not math.isfinite(amb.period):
        raise InputError("ambient.period: required when ambient.amplitude is not 0")
    return amb


def _optional_sections(raw: dict, dim: int, preset: dict) -> dict:
    amb = _ambient(raw)
    time = _section(raw, "time", TimeSec, {
        "t_end": (_float, ..., _positive), "cfl": (_float, 0.25, _positive),
        "acoustic_cfl": (_float, None, _positive), "substeps": (_int, 1, _positive),
        "output_interval": (_float, 1.0, _positive), "dt_max": (_float_or_inf, math.inf, _positive),
        "dt_min": (_float, 1e-9, _positive), "settle": (_float, 0.0, _nonneg)}, required=True)
    ref = _section(raw, "reference", Reference, {
        "model": (_str, "none", _one_of(REFERENCE_MODELS)), "R0": (_float, None, _positive),
        "R_inf": (_float, None, _positive), "P_B0": (_float, None, _positive),
        "window": (_window, None, None), "tolerance": (_float, None, _positive)}) or Reference()
    if ref.tolerance is not None and ref.model == "none":
        raise InputError("reference.tolerance: needs a reference.model")
    if ref.model != "none" and ref.R0 is None:
        raise InputError("reference.R0: required when reference.model is not 'none'")
    if ref.model in ("rp_planar", "rp_circular", "rp_spherical_shell") and ref.R_inf is None:
        raise InputError(f"reference.R_inf: required for reference.model = '{ref.model}'")
    solver = _section(raw, "solver", Solver, {
        "ksp_type": (_str, "bcgs", None), "pc_type": (_str, "gamg", None),
        "rtol": (_float, 1e-8, _positive), "atol": (_float, 1e-50, _positive),
        "max_it": (_int, 1000, _petsc_int),
        "relaxation_time": (_float_or_inf, preset["relaxation_time"], _positive),
        "divergence_time": (_float, preset["divergence_time"], _nonneg),
        "divergence": (_str, preset["divergence"], _one_of(("plain", "corrected"))),
        "boundary": (_str, preset["boundary"], _one_of(("ghost", "penalty"))),
        "interface_row": (_str, preset["interface_row"], _one_of(("seen", "pressure", "bulk")))})
    solver = solver or Solver(relaxation_time=preset["relaxation_time"],
                              divergence_time=preset["divergence_time"],
                              divergence=preset["divergence"],
                              boundary=preset["boundary"], interface_row=preset["interface_row"])
    st = _section(raw, "surface_tension", SurfaceTension, {
        "sigma": (_float, ..., _nonneg), "model": (_str, preset["st_model"], _one_of(("csf", "adami", "jump"))),
        "smooth": (_str, "auto", _one_of(("auto", "on", "off")))})
    out = _section(raw, "output", Output, {
        "fields": (_strings, Output.fields, _known(FIELD_NAMES)),
        "interval": (_float, None, _positive),
        "checkpoint_interval": (_float, None, _positive),
        "diagnostics": (_strings, Output.diagnostics, _known(DIAGNOSTIC_NAMES))}) or Output()
    if ref.model != "none" and "bubble" not in out.diagnostics:
        raise InputError("output.diagnostics: must include 'bubble' for reference.model = "
                         f"'{ref.model}' (its errors are of the bubble's R and P_B)")
    _check_output_counts(time, out)
    phys = _section(raw, "physics", Physics, {"gravity": (_vec(dim), None, None),
                                              "interface_viscosity": (_bool, False, None)}) \
        or Physics()
    _check_gravity_reference(ref, phys)
    shift = _section(raw, "shifting", Shifting, {
        "coeff": (_float, 0.05, _shift_coeff), "interval": (_int, 1, _positive),
        "max_frac": (_float, 0.1, _positive)})
    return dict(ambient=amb, time=time, reference=ref, solver=solver, surface_tension=st,
                output=out, physics=phys, shifting=shift)


def _check_gravity_reference(ref: Reference, phys: Physics) -> None:
    """A reference that does not carry gravity is refused before the run, not after it."""
    g = phys.gravity
    if ref.model == "none" or g is None or not any(g):
        return
    if ref.model != "rp_planar":
        raise InputError(f"physics.gravity: the {ref.model} reference does not carry gravity")
    if any(g[:-1]) or not g[-1] < 0.0:
        raise InputError("physics.gravity: rp_planar takes gravity only along -y (the last "
                         "axis, onto the floor)")


PETSC_INT_MAX = 2**31 - 1      # PetscInt is 32-bit in the usual builds


def _petsc_int(v):
    if v <= 0:
        return "must be > 0"
    return None if v <= PETSC_INT_MAX else "must be < 2**31 (PETSc's 32-bit integer)"


MAX_OUTPUTS = 1e6


def _check_output_counts(time: TimeSec, out: Output) -> None:
    """Refuse an output or checkpoint interval that would write more than MAX_OUTPUTS times."""
    every = [("output.interval", out.interval) if out.interval is not None
             else ("time.output_interval", time.output_interval)]
    if out.checkpoint_interval is not None:
        every.append(("output.checkpoint_interval", out.checkpoint_interval))
    for name, dt in every:
        n = time.t_end / dt
        if n > MAX_OUTPUTS * (1 + 1e-9):
            raise InputError(f"{name}: {dt:g} would make {n:.3g} outputs up to time.t_end = "
                             f"{time.t_end:g} (at most {MAX_OUTPUTS:.0e})")


def _shift_coeff(v):
    # a call damps a mode by 1 - D lambda, lambda h^2 <= 2.74 on the lattice (physics/shifting.py)
    return None if 0.0 <= v < 0.7 else "must be in [0, 0.7): a shifting call is unstable above 0.73"


DIAGNOSTIC_NAMES = ("bubble", "conservation", "front", "rising", "drop")     # diagnostics.DIAGNOSTICS
# particle fields [output] fields may name: those every run has (particles.Particles), and
# those of the models that the fields file can hold (a model's field absent from a run is
# not written)
FIELD_NAMES = ("x", "v", "m", "rho", "p", "phase", "gid", "ustar", "p_seen", "sigma_ref")


TOP_KEYS = ("scene", "domain", "region", "wall", "phase", "ambient", "time", "reference",
            "solver", "surface_tension", "output", "physics", "shifting")


def from_dict(raw: dict, source: str = "<memory>", base: Path = Path(".")) -> Config:
    """Check a parsed scene table in full and build the :class:`Config`."""
    for key in raw:
        if key not in TOP_KEYS:
            raise InputError(f"{key}: unknown key (top level)")
    scene, domain = _scene(raw, base)
    preset = METHODS[scene.method]
    phases = _phases(raw, preset)
    regions = _regions(raw, scene.dim, domain, phases, base, preset)
    if not regions:
        raise InputError("region: the scene has no regions, so no particles")
    walls = _walls(raw, scene.dim, base, domain)
    extent = min(u - l for l, u in zip(domain.lower, domain.upper))
    if not scene.dx < extent:
        raise InputError(f"scene.dx: {scene.dx:g} is not smaller than the domain's smallest "
                         f"extent {extent:g}")
    _check_size(scene, regions, walls)
    for d in [k for k, per in enumerate(domain.periodic) if per]:
        cells = (domain.upper[d] - domain.lower[d]) / scene.dx
        if abs(cells - round(cells)) > 1e-6 * max(cells, 1.0):
            raise InputError(f"scene.dx: {scene.dx:g} does not divide the periodic length "
                             f"{domain.upper[d] - domain.lower[d]:g} of axis {d} ({cells:.4g} "
                             f"spacings): the lattice would leave a gap at the seam")
    used = {r.phase for r in regions}
    for name in used:
        if name not in phases:
            raise InputError(f"phase.{name}: a region uses phase '{name}' but it is not defined")
    rest = _optional_sections(raw, scene.dim, preset)
    if rest["reference"].model != "none" and not {"gas", "liquid"} <= used:
        missing = "gas" if "gas" not in used else "liquid"
        raise InputError(f"reference.model: '{rest['reference'].model}' is a bubble in a liquid, "
                         f"but no region is {missing}")
    return Config(scene=scene, domain=domain, regions=regions, walls=walls, phases=phases,
                  source=source, raw=raw, **rest)


def read_text(path: str | Path) -> str:
    """A scene file's text. Raises InputError with a one-line message."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path}: scene file does not exist")
    try:
        return p.read_text()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the scene file ({exc.strerror or exc})") from None


def load(path: str | Path, overrides: tuple = (), text: str | None = None) -> Config:
    """Read (or take ``text`` as the file's contents), override and check a scene file.
    Raises InputError with a one-line message."""
    p = Path(path)
    try:
        raw = tomllib.loads(read_text(p) if text is None else text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise InputError(f"{path}: a value is nested too deeply") from None
    for a in overrides:
        apply_override(raw, a)
    return from_dict(raw, source=str(p), base=p.parent)
