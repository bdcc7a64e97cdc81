"""Robustness of the scene checks and the run directory: inputs that used to give a run that
cannot be restarted, a path outside ``runs/``, silently dropped output, a silent no-op restart,
a PETSc integer wrap, or a misleading exit 3. Each is refused with one line (exit 2) or written
back correctly."""
import copy
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cisph_par import config, config_text
from cisph_par.cli import main
from cisph_par.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "config" / "planar_rp_1000.toml"
BASE = tomllib.loads(PLANAR.read_text())
SMALL = ["--set", "scene.dx=0.2", "--set", "time.output_interval=0.05",
         "--set", "solver.rtol=1e-10", "--quiet"]


def raw(**edits) -> dict:
    """The planar scene with ``section.key`` edits (``time__t_end=1.0``)."""
    r = copy.deepcopy(BASE)
    for k, v in edits.items():
        sec, key = k.split("__")
        r.setdefault(sec, {})[key] = v
    return r


def refused(r: dict, key: str) -> str:
    with pytest.raises(InputError) as exc:
        config.from_dict(r)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(key + ": "), msg
    return msg


# ----------------------------------------------------------------------------- 1: TOML escapes
NASTY = ["a\nb", "tab\there", "\x01", "\x00", "\x7f", "cr\rlf\n", "\b\f", 'quote"', "back\\",
         "\\u0041", "\x1f\x1e", "é ü 中 \U0001f600", "", "'single'", '"""', "\u2028\u2029"]


@pytest.mark.parametrize("s", NASTY)
def test_dumps_roundtrips_nasty_strings(s):
    r = raw(scene__name=s, solver__ksp_type=s)
    r["region"][0]["shape"]["type"] = s
    r["reference"]["model"] = [s, {"k": s}]
    assert tomllib.loads(config_text.dumps(r)) == r


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.text(max_size=30))
def test_dumps_roundtrips_any_string(s):
    r = raw(scene__name=s, solver__pc_type=s)
    r["wall"][0]["shape"]["type"] = s
    assert tomllib.loads(config_text.dumps(r)) == r


# ----------------------------------------------------------------------------- 2: scene.name, --out
@pytest.mark.parametrize("name", ["a/b", "../x", "..", ".", ".hidden", "a\nb", "a\tb", "a\x01b",
                                  "a\\b", "", "x/../y"])
def test_scene_name_must_be_a_plain_name(name):
    refused(raw(scene__name=name), "scene.name")


@pytest.mark.parametrize("name", ["planar_rp_1000", "a b", "bubble-2.v3", "é"])
def test_scene_name_plain_names_accepted(name):
    config.from_dict(raw(scene__name=name))


def test_empty_out_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc = main(["run", str(PLANAR), "--out", "", "--set", "time.t_end=0.05", *SMALL])
    cap = capsys.readouterr()
    err = cap.err.splitlines()
    assert rc == 2 and len(err) == 1 and "--out" in err[0], cap
    assert not (tmp_path / "runs").exists()


# ----------------------------------------------------------------------------- 3: output.fields
def test_unknown_output_field_is_refused():
    msg = refused(raw(output__fields=["x", "v", "rh"]), "output.fields")
    assert "'rh'" in msg and all(k in msg for k in ("x", "rho", "gid", "ustar", "sigma_ref"))


def test_known_output_fields_accepted():
    config.from_dict(raw(output__fields=["x", "v", "m", "rho", "p", "phase", "gid", "ustar",
                                         "p_seen", "sigma_ref"]))


# ----------------------------------------------------------------------------- 4: restart past t_end
def test_restart_with_t_end_at_or_before_checkpoint_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(PLANAR), "--out", str(out), "--set", "time.t_end=0.1", *SMALL]) == 0
    ck = str(out / "checkpoint.h5")
    before = (out / "series.csv").read_text()
    for t_end in ("0.1", "0.05"):
        capsys.readouterr()
        rc = main(["run", str(PLANAR), "--out", str(out), "--set", f"time.t_end={t_end}",
                   *SMALL, "--restart", ck])
        cap = capsys.readouterr()
        err = cap.err.splitlines()
        assert rc == 2 and len(err) == 1, cap
        assert "t = 0.1" in err[0] and f"t_end = {t_end}" in err[0], err
    assert (out / "series.csv").read_text() == before


# ----------------------------------------------------------------------------- 5: solver.max_it
@pytest.mark.parametrize("n", [2**31, 2**31 + 5, 2**63])
def test_max_it_beyond_petsc_int_is_refused(n):
    refused(raw(solver__max_it=n), "solver.max_it")


def test_max_it_largest_petsc_int_accepted():
    config.from_dict(raw(solver__max_it=2**31 - 1))


# ----------------------------------------------------------------------------- 6: output counts
@pytest.mark.parametrize("key,value", [("time.output_interval", 1e-5),
                                       ("output.interval", 1e-6),
                                       ("output.checkpoint_interval", 5e-5)])
def test_interval_that_makes_too_many_outputs_is_refused(key, value):
    sec, k = key.split(".")
    msg = refused(raw(**{f"{sec}__{k}": value}), key)
    assert "outputs" in msg


def test_interval_at_the_limit_accepted():
    config.from_dict(raw(time__output_interval=70.0 / 1e6, output__checkpoint_interval=7e-5))


def test_too_many_outputs_cli_exit_2(tmp_path, capsys):
    rc = main(["run", str(PLANAR), "--out", str(tmp_path / "run"),
               "--set", "time.output_interval=1e-9"])
    cap = capsys.readouterr()
    err = cap.err.splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("cisph_par: error: time."), cap
    assert not (tmp_path / "run").exists()


def test_ranks_given_different_scenes_are_refused(tmp_path):
    """An MPMD launch whose ranks get different command lines (rank 1 another p0) must stop
    in one line with exit 2 before anything is written, not run rank 0's scene.toml with
    rank 1's physics or hang."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               PYTHONPATH=str(Path(__file__).resolve().parent.parent / "src"))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cisph_par", "run", "config/planar_rp_10.toml", "--out",
           str(out), "--set", "time.t_end=0.2", "--quiet"]
    proc = subprocess.run(["mpirun", "--oversubscribe", "-q", "-n", "1", *cmd, ":", "-n", "1",
                           *cmd, "--set", "ambient.p0=25.0"], cwd=Path(__file__).parent.parent,
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "rank 1 was given another command line than rank 0" in proc.stderr
    assert not out.exists()


def test_sigterm_while_the_gas_settles_stops_cleanly(tmp_path):
    """A stop signal during the settling before t = 0 ends the run at the next step with one
    line saying there is nothing to resume yet, exit 0, no traceback (it was exit 143 with no
    word)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), OPENBLAS_NUM_THREADS="1")
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cisph_par", "run", "config/circular_rp_10.toml",
                             "--out", str(out), "--set", "scene.dx=0.1", "--set", "time.settle=400"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        for line in proc.stdout:                    # wait until the settling reports progress
            if line.startswith("settling") or time.monotonic() > deadline:
                break
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0 and "Traceback" not in stderr, stderr
    assert "stopped by signal while the gas settled" in stdout
    assert not (out / "checkpoint.h5").exists()


@pytest.mark.parametrize("sets,key", [
    (("wall.0.shape.lower=[0.0, -0.8]",), "wall[0].shape: wall lies (partly) outside the domain"),
    (("scene.dx=1e300",), "scene.dx"),
    (("scene.dx=1e-300",), "scene.dx"),
    (('region.0.phase="liquid"',), "reference.model: 'rp_planar' is a bubble in a liquid, but "
                                   "no region is gas"),
])
def test_more_bad_scenes_are_input_errors_naming_the_key(sets, key, capsys, tmp_path):
    """A wall outside the domain (it was exit 3, unstable), a spacing at the float range's
    ends (an OverflowError traceback), an RP reference with no gas (NaN radii, exit 0)."""
    rc = main(["run", str(ROOT / "config" / "planar_rp_10.toml"), "--out", str(tmp_path / "r")]
              + [x for s in sets for x in ("--set", s)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and key in err[0], err
    assert not (tmp_path / "r").exists()


def test_polygon_with_a_nan_vertex_is_refused(tmp_path):
    import meshio
    import numpy as np
    pts = np.array([[0.1, 0.1, 0], [0.9, 0.1, 0], [np.nan, 0.9, 0]])
    meshio.write(tmp_path / "tri.vtk", meshio.Mesh(pts, [("line", np.array([[0, 1], [1, 2],
                                                                           [2, 0]]))]))
    raw = {"scene": {"name": "p", "dim": 2, "dx": 0.02},
           "domain": {"lower": [0, 0], "upper": [1, 1]},
           "region": [{"phase": "liquid", "shape": {"type": "polygon", "file": "tri.vtk"}}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1.0}},
           "ambient": {"p0": 0.0}, "time": {"t_end": 1.0}}
    with pytest.raises(InputError, match="not a finite number"):
        config.from_dict(raw, base=tmp_path)


@pytest.mark.parametrize("name,text,why", [
    ("notes.obj", "hello world\n", "no 2D points in it"),
    ("empty.obj", "", "no 2D points in it"),
    ("bad.vtk", "garbage\x00\x01", "Illegal VTK header"),       # meshio called sys.exit(1)
])
def test_a_polygon_file_that_is_not_a_mesh_is_one_line(tmp_path, capsys, name, text, why):
    (tmp_path / name).write_text(text)
    raw = {"scene": {"name": "p", "dim": 2, "dx": 0.02},
           "domain": {"lower": [0, 0], "upper": [1, 1]},
           "region": [{"phase": "liquid", "shape": {"type": "polygon", "file": name}}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1.0}},
           "ambient": {"p0": 0.0}, "time": {"t_end": 1.0}}
    with pytest.raises(InputError, match=f"{name}: cannot read mesh \\({why}\\)"):
        config.from_dict(raw, base=tmp_path)
    cap = capsys.readouterr()
    assert not cap.out and not cap.err              # meshio's own print is not let through


def test_a_spacing_the_machine_cannot_hold_is_refused_before_anything(tmp_path, capsys,
                                                                     monkeypatch):
    """Under the particle cap, but more memory than the host has: one line, exit 2, no run
    directory (it used to build until the kernel killed it)."""
    import cisph_par.resources as res
    monkeypatch.setattr(res, "_available_bytes", lambda: 2e9)      # a 2 GB machine
    out = tmp_path / "r"
    rc = main(["run", str(ROOT / "config" / "planar_rp_10.toml"), "--out", str(out),
               "--set", "scene.dx=0.002"])                         # 2.5e5 x 4 ~ 1e6 particles
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert re.search(r"scene\.dx: 0\.002 makes about 1\.\d+e\+06 particles, which need about "
                     r"\S+ GB of memory; the job's host has 2 GB available", err[0]), err[0]
    assert not out.exists()
    from mpi4py import MPI
    cfg = config.load(str(ROOT / "config" / "planar_rp_10.toml"), ("scene.dx=0.002",))
    monkeypatch.setattr(res, "_available_bytes", lambda: 16e9)     # it fits a 16 GB one
    res.check_memory(cfg, MPI.COMM_SELF)
