"""Scene files: every key checked, one clear line per problem, exit status 2."""
import copy
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cisph_par import GAS, LIQUID, WALL, config, scene
from cisph_par.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "config" / "planar_rp_1000.toml"


def raw():
    return tomllib.loads(PLANAR.read_text())


def bad(mutate, match):
    r = raw()
    mutate(r)
    with pytest.raises(InputError, match=match):
        config.from_dict(r)


def test_planar_scene_loads_and_fills_exactly():
    cfg = config.load(PLANAR)
    assert cfg.scene.dim == 2 and cfg.domain.periodic == (True, False)
    init = scene.build(cfg)
    dx = cfg.scene.dx
    n_gas = np.count_nonzero(init.phase == GAS)
    n_liq = np.count_nonzero(init.phase == LIQUID)
    n_wall = np.count_nonzero(init.phase == WALL)
    # exact initial volumes: R(0) = gas area / width = 2.5
    assert n_gas * dx * dx == pytest.approx(2.5, rel=1e-12)
    assert n_liq * dx * dx == pytest.approx(3.5, rel=1e-12)
    assert n_wall == 4 * 10
    assert np.array_equal(init.gid, np.arange(init.n))
    gas = init.phase == GAS
    assert init.m[gas] == pytest.approx(1.0 * dx * dx)
    assert init.m[~gas & (init.phase == LIQUID)] == pytest.approx(1000.0 * dx * dx)
    # staggered gas rows are shifted by dx/2, still inside the periodic width
    assert np.all((init.x[:, 0] >= 0) & (init.x[:, 0] < 1.0))


def test_later_region_cuts_earlier_and_linear_velocity():
    r = {"scene": {"name": "b", "dim": 2, "dx": 0.05},
         "domain": {"lower": [0, 0], "upper": [2, 2]},
         "region": [{"phase": "liquid", "shape": {"type": "box", "lower": [0, 0], "upper": [2, 2]},
                     "velocity_gradient": [[1.0, 0.0], [0.0, -1.0]]},
                    {"phase": "gas", "lattice": "square",
                     "shape": {"type": "circle", "center": [1, 1], "radius": 0.5}}],
         "phase": {"liquid": {"model": "incompressible", "rho": 1000.0},
                   "gas": {"model": "isothermal", "rho": 1.0, "c": 4.0}},
         "ambient": {"p0": 20.0}, "time": {"t_end": 1.0}}
    init = scene.build(config.from_dict(r))
    gas = init.phase == GAS
    assert init.n == 40 * 40
    assert np.all(np.hypot(*(init.x[gas] - 1).T) <= 0.5)
    assert np.all(np.hypot(*(init.x[~gas] - 1).T) > 0.5)
    assert abs(np.count_nonzero(gas) * 0.05 ** 2 - np.pi * 0.25) < 0.02
    liq = ~gas
    assert np.allclose(init.v[liq], init.x[liq] * [1.0, -1.0])


def test_shell_and_polygon(tmp_path):
    import meshio
    pts = np.array([[0.1, 0.1, 0], [0.9, 0.1, 0], [0.5, 0.9, 0]])
    meshio.write(tmp_path / "tri.vtk", meshio.Mesh(pts, [("line", np.array([[0, 1], [1, 2], [2, 0]]))]))
    r = {"scene": {"name": "p", "dim": 2, "dx": 0.02}, "domain": {"lower": [0, 0], "upper": [1, 1]},
         "region": [{"phase": "liquid", "shape": {"type": "polygon", "file": "tri.vtk"}}],
         "phase": {"liquid": {"model": "incompressible", "rho": 1.0}},
         "ambient": {"p0": 0.0}, "time": {"t_end": 1.0}}
    init = scene.build(config.from_dict(r, base=tmp_path))
    assert abs(init.n * 0.02 ** 2 - 0.5 * 0.8 * 0.8) < 0.01
    r3 = {"scene": {"name": "s", "dim": 3, "dx": 0.1}, "domain": {"lower": [-1] * 3, "upper": [1] * 3},
          "region": [{"phase": "liquid", "shape": {"type": "shell", "center": [0, 0, 0],
                                                   "r_inner": 0.5, "r_outer": 1.0}}],
          "phase": {"liquid": {"model": "incompressible", "rho": 1.0}},
          "ambient": {"p0": 0.0}, "time": {"t_end": 1.0}}
    init = scene.build(config.from_dict(r3))
    vol = 4 / 3 * np.pi * (1 - 0.125)
    assert abs(init.n * 1e-3 - vol) / vol < 0.05


def test_unknown_key():
    bad(lambda r: r["scene"].update(dxx=1.0), r"scene\.dxx: unknown key")


def test_unknown_top_level_key():
    bad(lambda r: r.update(bogus={}), r"bogus: unknown key")


def test_wrong_type():
    bad(lambda r: r["scene"].update(dx="small"), r"scene\.dx: must be a number")


def test_non_positive_dx():
    bad(lambda r: r["scene"].update(dx=-0.1), r"scene\.dx: must be > 0")


def test_region_outside_domain():
    bad(lambda r: r["region"][1]["shape"].update(upper=[1.0, 7.5]), r"region\[1\]\.shape: .*outside the domain")


def test_missing_mesh_file():
    def m(r):
        r["region"][0]["shape"] = {"type": "polygon", "file": "nowhere.msh"}
    bad(m, r"region\[0\]\.shape\.file: mesh file 'nowhere.msh' does not exist")


def test_no_particles():
    bad(lambda r: r.update(region=[]), r"region: the scene has no regions")
    r = raw()
    r["region"] = [{"phase": "gas", "shape": {"type": "box", "lower": [0, 0], "upper": [0.01, 0.01]}}]
    r.pop("reference", None)        # a gas alone has no bubble reference
    with pytest.raises(InputError, match="no particles"):
        scene.build(config.from_dict(r))


def test_missing_required_and_bad_choice():
    bad(lambda r: r["time"].pop("t_end"), r"time\.t_end: required key is missing")
    bad(lambda r: r["scene"].update(kernel="gauss"), r"scene\.kernel: must be one of")
    bad(lambda r: r["phase"]["gas"].update(model="ideal"), r"phase\.gas\.model: must be one of")
    bad(lambda r: r["region"][0].update(phase="oil"), r"region\[0\]\.phase: must be one of")


def test_set_overrides_with_same_checks():
    r = raw()
    config.apply_override(r, "scene.dx=0.05")
    config.apply_override(r, "time.t_end=140")
    config.apply_override(r, "region.0.lattice=square")
    cfg = config.from_dict(r)
    assert cfg.scene.dx == 0.05 and cfg.time.t_end == 140.0 and cfg.regions[0].lattice == "square"
    with pytest.raises(InputError, match=r"scene\.dx: must be > 0"):
        config.load(PLANAR, ("scene.dx=-1",))
    with pytest.raises(InputError, match=r"scene\.nope: unknown key"):
        config.load(PLANAR, ("scene.nope=1",))
    with pytest.raises(InputError, match="must be key=value"):
        config.load(PLANAR, ("scene.dx",))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "cisph_par", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def test_cli_errors_are_one_line_exit_2(tmp_path):
    p = _cli("run", str(tmp_path / "missing.toml"))
    assert p.returncode == 2 and "does not exist" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    p = _cli("run", str(PLANAR), "--set", "scene.dx=-0.1")
    assert p.returncode == 2 and "scene.dx: must be > 0" in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[scene\nname = 1")
    p = _cli("run", str(bad_toml))
    assert p.returncode == 2 and "not valid TOML" in p.stderr and "Traceback" not in p.stderr


def test_split_petsc_args():
    from cisph_par.cli import split_petsc_args
    ours, petsc = split_petsc_args(["run", "-ppe_ksp_monitor", "s.toml", "--set", "a.b=-1",
                                    "-ppe_ksp_type", "gmres", "-log_view"])
    assert ours == ["run", "s.toml", "--set", "a.b=-1"]
    assert petsc == ["-ppe_ksp_monitor", "-ppe_ksp_type", "gmres", "-log_view"]


def test_dumps_round_trip():
    r = raw()
    config.apply_override(r, "scene.dx=0.05")
    text = config.dumps(r)
    again = config.from_dict(tomllib.loads(text))
    assert again == config.from_dict(r)


@pytest.mark.parametrize("width", [1.0, 3.9, 7.8, 15.6])
def test_staggered_rows_keep_every_particle_at_any_periodic_width(width):
    r = raw()
    config.apply_override(r, f"domain.upper=[{width}, 7.0]")
    config.apply_override(r, f"region.0.shape.upper=[{width}, 2.5]")
    config.apply_override(r, f"region.1.shape.upper=[{width}, 6.0]")
    config.apply_override(r, f"wall.0.shape.upper=[{width}, 0.0]")
    config.apply_override(r, "scene.dx=0.05")
    init = scene.build(config.from_dict(r))
    cols = round(width / 0.05)
    assert np.count_nonzero(init.phase == GAS) == 50 * cols
    gx = np.sort(init.x[init.phase == GAS][:, 0])
    assert np.min(np.diff(np.unique(np.round(gx, 9)))) > 0.02      # no two on one spot


def test_absurd_spacing_is_an_input_error():
    with pytest.raises(InputError, match=r"^scene\.dx: .* particles"):
        config.load(PLANAR, ("scene.dx=1e-300",))
    with pytest.raises(InputError, match=r"^scene\.dx: must be finite"):
        config.load(PLANAR, ("scene.dx=inf",))


def test_spacing_must_divide_the_periodic_length():
    with pytest.raises(InputError, match=r"^scene\.dx: 0\.07 does not divide the periodic length 1"):
        config.load(PLANAR, ("scene.dx=0.07",))
    config.load(PLANAR, (f"scene.dx={1 / 14!r}",))


def test_boundary_density_kernel_and_shifting_keys():
    cfg = config.load(PLANAR)
    assert cfg.solver.boundary == "ghost" and cfg.phases["gas"].density_kernel == "quintic"
    assert cfg.shifting is None                              # absent: not computed
    cfg = config.load(PLANAR, ("solver.boundary=penalty", "phase.gas.density_kernel=scene",
                               "shifting.coeff=0.1", "shifting.interval=5"))
    assert cfg.solver.boundary == "penalty" and cfg.phases["gas"].density_kernel == "scene"
    assert cfg.shifting.coeff == 0.1 and cfg.shifting.interval == 5
    assert config.load(PLANAR, ("solver.interface_row=pressure",)).solver.interface_row == \
        "pressure"
    with pytest.raises(InputError, match=r"solver\.interface_row: must be one of"):
        config.load(PLANAR, ("solver.interface_row=none",))
    with pytest.raises(InputError, match=r"solver\.boundary: must be one of"):
        config.load(PLANAR, ("solver.boundary=mirror",))
    with pytest.raises(InputError, match=r"shifting\.coeff: must be in \[0, 0\.7\)"):
        config.load(PLANAR, ("shifting.coeff=0.8",))
    with pytest.raises(InputError, match=r"phase\.liquid\.density_kernel: unknown key"):
        config.load(PLANAR, ("phase.liquid.density_kernel=quintic",))
