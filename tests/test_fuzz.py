"""Fuzzing the scene checks: malformed scenes and ``--set`` values never give a traceback.

Every mutation of a real scene (wrong types, unknown keys, non-finite, zero or negative numbers,
wrong array lengths, missing tables and keys, garbage strings, nested garbage) must end in an
:class:`InputError` whose one-line message starts with the key path it is about
(``region[0].shape.lower[1]: must be finite, got nan``). In-process for speed: hypothesis drives
``config.from_dict`` / ``config.apply_override``; a handful of representative cases then go
through ``cisph_par.cli.main`` to check exit status 2 and the single stderr line. The tests at
the end are regressions for the bugs this found, each with its reproducer.
"""
import copy
import datetime
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cisph_par import config, config_text
from cisph_par.cli import main
from cisph_par.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "config" / "planar_rp_1000.toml"


def _base() -> dict:
    """The planar scene with every optional section and key filled in (still valid)."""
    raw = tomllib.loads(PLANAR.read_text())
    raw["scene"]["method"] = "ci-sph"
    raw["region"][1]["velocity"] = [0.0, 0.0]
    raw["wall"][0]["lattice"] = "square"
    raw["time"].update(dt_max=1.0, dt_min=1e-9)
    raw.setdefault("solver", {}).update(max_it=1000, atol=1e-50)
    raw["output"] = {"fields": ["x", "v", "p"], "interval": 0.5, "checkpoint_interval": 1.0}
    raw["physics"] = {"gravity": [0.0, -9.81]}
    raw["surface_tension"] = {"sigma": 0.0, "model": "csf"}
    return raw


BASE = _base()
CHOICES = {"kernel": config.KERNELS, "lattice": config.LATTICES, "type": tuple(config.SHAPE_KEYS),
           "model": config.REFERENCE_MODELS + ("incompressible", "isothermal", "csf", "adami"),
           "phase": ("liquid", "gas")}
POSITIVE = {"scene.dx", "phase.liquid.rho", "phase.gas.rho", "phase.gas.c", "time.t_end",
            "time.cfl", "time.output_interval", "time.dt_max", "time.dt_min", "ambient.period",
            "reference.R0", "reference.R_inf", "solver.rtol", "solver.atol", "solver.max_it",
            "output.interval", "output.checkpoint_interval", "scene.h_factor"}
NON_NEGATIVE = {"phase.liquid.nu", "surface_tension.sigma"}
REQUIRED = ["scene", "scene.name", "scene.dim", "scene.dx", "domain", "domain.lower",
            "domain.upper", "phase", "phase.liquid", "phase.gas", "phase.liquid.model",
            "phase.liquid.rho", "phase.gas.model", "phase.gas.rho", "phase.gas.c", "region",
            "region[0].phase", "region[1].shape", "region[0].shape.type", "region[1].shape.upper",
            "wall[0].shape", "wall[0].shape.lower", "ambient", "ambient.p0", "ambient.period",
            "time", "time.t_end", "reference.R0", "reference.R_inf", "surface_tension.sigma"]
# every key name the checks know: a generated key outside this set is certainly unknown
KNOWN = set(config.TOP_KEYS) | {"center", "radius", "r_inner", "r_outer", "file", "liquid",
                                 "gas", "velocity_gradient", "window", "P_B0"}
KEY_PATH = re.compile(r"(%s)(\[\d+\])*(: |\..*: )" % "|".join(config.TOP_KEYS))


def _walk(node, path=()):
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            KNOWN.add(k)
            yield from _walk(v, path + (k,))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            yield from _walk(v, path + (k,))


NODES = list(_walk(BASE))[1:]


def show(path) -> str:
    """A path as the checks name it: ``region[0].shape.lower[1]``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def dotted(path) -> str:
    """A path as ``--set`` takes it: ``region.0.shape.lower.1``."""
    return ".".join(str(p) for p in path)


def kind(v) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "str"
    if isinstance(v, dict):
        return "table"
    if v and all(isinstance(x, dict) for x in v):
        return "tables"
    return "array"


def paths_of(*kinds):
    return [p for p, v in NODES if kind(v) in kinds]


def put(raw, path, value):
    node = raw
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def delete(raw, path):
    node = raw
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]


def parse(shown: str):
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"\.|\[|\]\.?", shown) if p)


# ----------------------------------------------------------------------------- strategies
finite = st.floats(allow_nan=False, allow_infinity=False)
text = st.text(max_size=12)
dates = st.dates() | st.datetimes() | st.times()
# printable: a key with a line break in it is a bug of its own (see the end)
unknown_key = st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1,
                      max_size=10).filter(lambda k: k not in KNOWN)
scalars = st.booleans() | st.integers() | finite | text | dates
garbage = st.recursive(scalars, lambda c: st.lists(c, max_size=3)
                       | st.dictionaries(unknown_key, c, max_size=3), max_leaves=8)
containers = st.lists(garbage, max_size=3) | st.dictionaries(unknown_key, garbage, max_size=3)

WRONG = {  # what a value of each kind must not be replaced by
    "float": st.booleans() | text | dates | containers,
    "int": st.booleans() | finite | text | dates | containers,
    "str": st.booleans() | st.integers() | finite | dates | containers,
    "bool": st.integers() | finite | text | dates | containers,
    "array": st.booleans() | st.integers() | finite | text | dates
    | st.dictionaries(unknown_key, garbage, max_size=3),
    "table": st.booleans() | st.integers() | finite | text | dates | st.lists(scalars, max_size=3),
    "tables": st.booleans() | st.integers() | finite | text | dates
    | st.dictionaries(unknown_key, garbage, max_size=3),
}


@st.composite
def mutation(draw):
    """(what was done, mutated scene dict, exact key path the message must start with or None)."""
    raw = copy.deepcopy(BASE)
    how = draw(st.sampled_from(["wrong_type", "unknown_key", "bad_number", "wrong_length",
                                "missing", "garbage_string", "nested_garbage"]))
    if how == "wrong_type":
        path = draw(st.sampled_from([p for p, _ in NODES]))
        value = draw(WRONG[kind(dict(NODES)[path])])
        put(raw, path, value)
        return f"{show(path)} = {value!r}", raw, show(path)
    if how == "unknown_key":
        path = draw(st.sampled_from([()] + paths_of("table")))
        key = draw(unknown_key)
        node = raw
        for p in path:
            node = node[p]
        node[key] = draw(garbage)
        return f"{show(path + (key,))} added", raw, show(path + (key,))
    if how == "bad_number":
        path = draw(st.sampled_from(paths_of("float", "int")))
        name = show(path)
        bad = [math.nan, -math.inf]
        if name in POSITIVE:
            bad += [0.0, -draw(st.floats(min_value=1e-300, max_value=1e300)), -1]
        if name in NON_NEGATIVE:
            bad += [-draw(st.floats(min_value=1e-300, max_value=1e300))]
        value = draw(st.sampled_from(bad))
        if name in ("scene.dim", "solver.max_it") and not isinstance(value, int):
            value = -1 if name == "solver.max_it" else 0
        put(raw, path, value)
        return f"{name} = {value!r}", raw, name
    if how == "wrong_length":
        path = draw(st.sampled_from([p for p in paths_of("array") if p[-1] != "fields"]))
        n = len(dict(NODES)[path])
        length = draw(st.integers(0, 5).filter(lambda k: k != n))
        put(raw, path, draw(st.lists(finite, min_size=length, max_size=length)))
        return f"{show(path)} of length {length}", raw, show(path)
    if how == "missing":
        name = draw(st.sampled_from(REQUIRED))
        delete(raw, parse(name))
        return f"{name} deleted", raw, None
    if how == "garbage_string":
        path = draw(st.sampled_from([p for p in paths_of("str") if p[-1] in CHOICES]))
        value = draw(text.filter(lambda s: s not in CHOICES[path[-1]]))
        put(raw, path, value)
        return f"{show(path)} = {value!r}", raw, show(path)
    path = draw(st.sampled_from([p for p, _ in NODES]))
    k = kind(dict(NODES)[path])
    if k in ("float", "int", "str", "bool"):
        value = draw(containers)
    elif k == "array":
        value = draw(st.lists(containers, min_size=1, max_size=3)
                     | st.dictionaries(unknown_key, garbage, max_size=3))
    elif k == "table":
        value = draw(st.dictionaries(unknown_key, garbage, min_size=1, max_size=3)
                     | st.lists(garbage, max_size=3))
    else:
        value = draw(st.lists(scalars | st.dictionaries(unknown_key, garbage, min_size=1),
                              min_size=1, max_size=3) | st.dictionaries(unknown_key, garbage))
    put(raw, path, value)
    return f"{show(path)} = {value!r}", raw, None


def check_message(msg: str, exact) -> None:
    assert "\n" not in msg and "Traceback" not in msg, msg
    if exact is not None:
        assert msg.startswith(exact + ": "), (exact, msg)
        return
    assert KEY_PATH.match(msg) or msg.endswith(": unknown key (top level)"), msg


FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def test_base_scene_is_valid():
    config.from_dict(copy.deepcopy(BASE))


@FUZZ
@given(mutation())
def test_malformed_scene_is_an_input_error_naming_the_key(case):
    what, raw, exact = case
    with pytest.raises(InputError) as exc:
        config.from_dict(raw)
    check_message(str(exc.value), exact)


def _literal(v) -> str:
    """``v`` as the TOML literal ``--set`` parses."""
    if isinstance(v, (datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return '"' + "".join(c if c.isascii() and (c.isalnum() or c in " _-.") else
                             f"\\U{ord(c):08x}" for c in v) + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_literal(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_literal(str(k))} = {_literal(x)}" for k, x in v.items()) + "}"
    return config_text._toml_value(v)


@st.composite
def bad_assignment(draw):
    """A ``--set key=value`` that must fail, with the key path its message must start with."""
    raw = copy.deepcopy(BASE)
    how = draw(st.sampled_from(["wrong_type", "bad_number", "garbage_string"]))
    if how == "wrong_type":
        path = draw(st.sampled_from([p for p, v in NODES if kind(v) not in ("table", "tables")]))
        value = draw(WRONG[kind(dict(NODES)[path])])
    elif how == "bad_number":
        path = draw(st.sampled_from(paths_of("float")))
        value = draw(st.sampled_from([math.nan, -math.inf]
                                     + ([0.0, -2.5] if show(path) in POSITIVE else [])))
    else:
        path = draw(st.sampled_from([p for p in paths_of("str") if p[-1] in CHOICES]))
        value = draw(text.filter(lambda s: s not in CHOICES[path[-1]]))
    return raw, f"{dotted(path)}={_literal(value)}", show(path)


@FUZZ
@given(bad_assignment())
def test_bad_set_value_is_an_input_error_naming_the_key(case):
    raw, assignment, exact = case
    assert tomllib.loads(f"v = {assignment.split('=', 1)[1]}")  # a real TOML literal
    with pytest.raises(InputError) as exc:
        config.apply_override(raw, assignment)
        config.from_dict(raw)
    check_message(str(exc.value), exact)


# no line breaks, no superscript digits: both are bugs of their own (see the end)
one_line = st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp", "No"))
set_key = st.lists(st.sampled_from(sorted({dotted(p) for p, _ in NODES}))
                   | st.text(one_line, max_size=6), min_size=1, max_size=3).map(".".join)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(set_key, st.sampled_from(["=", "", "==", " = "]),
       (st.text(one_line, max_size=20) | scalars.map(str)).filter(lambda v: len(v.splitlines()) < 2
                                                                  and v == v.strip("\r\n")))
def test_any_set_string_is_checked_never_a_crash(key, eq, value):
    raw = copy.deepcopy(BASE)
    assignment = f"{key}{eq}{value}"
    try:
        config.apply_override(raw, assignment)
    except InputError as exc:
        assert str(exc).startswith("--set ") and "\n" not in str(exc), str(exc)
        return
    try:
        config.from_dict(raw)
    except InputError as exc:
        check_message(str(exc), None)


# ----------------------------------------------------------------------------- through the CLI
CLI_SETS = [("scene.dx=-0.1", "scene.dx"), ("scene.dx=nan", "scene.dx"),
            ("domain.lower=[0.0]", "domain.lower"), ("region.0.shape.type=hexagon",
                                                     "region[0].shape.type"),
            ("time.t_end=\"soon\"", "time.t_end"), ("phase.gas.c=1979-05-27", "phase.gas.c"),
            ("region.7.phase=gas", "--set region.7.phase"), ("bogus.key=1", "bogus"),
            ("scene.dim=2.5", "scene.dim"), ("solver.max_it=-3", "solver.max_it")]


@pytest.mark.parametrize("assignment,key", CLI_SETS)
def test_cli_bad_set_exit_2_one_line(assignment, key, capsys, tmp_path):
    rc = main(["run", str(PLANAR), "--out", str(tmp_path / "run"), "--set", assignment])
    cap = capsys.readouterr()
    assert rc == 2 and not cap.out, cap
    err = cap.err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"cisph_par: error: {key}"), err
    assert not (tmp_path / "run").exists()          # nothing written for bad input


CLI_FILES = {
    "missing_table": (lambda t: t.replace("[ambient]", "[ambiance]"), "ambiance: unknown key"),
    "wrong_type": (lambda t: t.replace("dim = 2", 'dim = "two"'), "scene.dim: must be"),
    "unknown_key": (lambda t: t.replace("t_end = 70.0", "t_end = 70.0\ncfll = 1"),
                    "time.cfll: unknown key"),
    "nested_garbage": (lambda t: t.replace("rho = 1000.0", "rho = {a = [[1], {b = 2}]}"),
                       "phase.liquid.rho: must be a number"),
    "bad_toml": (lambda t: t.replace("dx = 0.1", "dx = 0.1.1"), "not valid TOML"),
    "empty": (lambda t: "", "scene: required table is missing"),
}


@pytest.mark.parametrize("name", list(CLI_FILES))
def test_cli_bad_scene_file_exit_2_one_line(name, capsys, tmp_path):
    edit, what = CLI_FILES[name]
    scene = tmp_path / "scene.toml"
    scene.write_text(edit(PLANAR.read_text()))
    rc = main(["run", str(scene), "--out", str(tmp_path / "run")])
    cap = capsys.readouterr()
    err = cap.err.splitlines()
    assert rc == 2 and not cap.out and len(err) == 1, cap
    assert err[0].startswith("cisph_par: error: ") and what in err[0], err


# ----------------------------------------------------------------------------- regressions
# Bugs this fuzzing found, fixed in config.py / errors.py; each keeps its reproducer.
INF_NOT_MEANT = ["scene.dx", "time.t_end", "time.cfl", "time.dt_min", "phase.gas.c",
                 "phase.liquid.rho", "phase.liquid.nu", "ambient.p0", "solver.rtol",
                 "domain.upper.1", "reference.window.1", "surface_tension.sigma"]


@pytest.mark.parametrize("key", INF_NOT_MEANT)
def test_regression_inf_accepted_where_a_finite_number_is_meant(key):
    raw = copy.deepcopy(BASE)
    with pytest.raises(InputError):
        config.apply_override(raw, f"{key}=inf")
        config.from_dict(raw)


@pytest.mark.parametrize("where", ["set", "file"])
def test_regression_deeply_nested_value_is_a_recursion_error(where, tmp_path):
    deep = "[" * 1000 + "]" * 1000
    scene = tmp_path / "deep.toml"
    scene.write_text(f"[scene]\nname = {deep}\n")
    try:
        if where == "set":
            config.apply_override(copy.deepcopy(BASE), f"scene.dx={deep}")
        else:
            config.load(scene)
        outcome = "accepted"
    except InputError:
        outcome = "input error"
    except RecursionError:  # not re-raised: pytest would print a 1000-frame traceback
        outcome = "RecursionError"
    assert outcome == "input error"


@pytest.mark.parametrize("how", ["key", "set"])
def test_regression_line_break_in_a_key_gives_a_two_line_message(how):
    raw = copy.deepcopy(BASE)
    raw["time"]["a\nb"] = 1
    with pytest.raises(InputError) as exc:
        if how == "set":
            config.apply_override(raw, "ambient\n")
        config.from_dict(raw)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("assignment", ["region.0.shape.lower.\u00b9=1", "region.\u00b2.phase=gas"])
def test_regression_superscript_digit_index_is_a_value_error(assignment):
    with pytest.raises(InputError):
        config.apply_override(copy.deepcopy(BASE), assignment)


def test_regression_unreadable_mesh_message_does_not_name_the_key(tmp_path):
    mesh = tmp_path / "mesh.txt"
    mesh.write_text("not a mesh\n")
    raw = copy.deepcopy(BASE)
    raw["region"][0]["shape"] = {"type": "polygon", "file": str(mesh)}
    with pytest.raises(InputError, match=r"^region\[0\]\.shape\.file: "):
        config.from_dict(raw)
