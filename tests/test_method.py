"""The method a scene gets: the validated method by default, the paper's as a preset; the
phase-pair table that builds a scene's models; what a scene declares (tolerance, diagnostics)."""
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import config
from cisph_par.cli import main
from cisph_par.integrator import Simulation
from cisph_par.physics.phases import INTERACTIONS, build_models

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "config" / "planar_rp_10.toml"


def minimal(**extra) -> dict:
    """A gas circle in a liquid box, written from the README's keys with nothing but physics."""
    raw = {"scene": {"name": "m", "dim": 2, "dx": 0.1},
           "domain": {"lower": [0, 0], "upper": [2, 2]},
           "region": [{"phase": "liquid", "shape": {"type": "box", "lower": [0, 0],
                                                    "upper": [2, 2]}},
                      {"phase": "gas", "shape": {"type": "circle", "center": [1, 1],
                                                 "radius": 0.5}}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1000.0},
                     "gas": {"model": "isothermal", "rho": 1.0, "c": 4.0}},
           "surface_tension": {"sigma": 1.0},
           "ambient": {"p0": 20.0}, "time": {"t_end": 1.0}}
    for key, value in extra.items():
        config.apply_override(raw, f"{key}={value}")
    return raw


def test_defaults_are_the_validated_method():
    cfg = config.from_dict(minimal())
    s = cfg.solver
    assert (s.boundary, s.interface_row, s.relaxation_time) == ("ghost", "bulk", 1.0)
    assert s.divergence_time is None         # by dimension: physics.phases.DIVERGENCE_TIME
    assert s.divergence == "plain"           # "corrected" is an option (validation.md 23.5)
    assert cfg.surface_tension.model == "jump"
    gas = cfg.phases["gas"]
    assert gas.nu == 1e-2 and gas.calibrate_mass and gas.density_kernel == "quintic"
    assert [r.lattice for r in cfg.regions] == ["square", "rings"]
    box_gas = config.from_dict(minimal(**{"region.1.shape": '{type = "box", lower = [0.5, 0.5], '
                                                             'upper = [1.5, 1.5]}'}))
    assert box_gas.regions[1].lattice == "staggered"


def test_paper_preset_is_the_printed_method():
    cfg = config.from_dict(minimal(**{"scene.method": '"paper"'}))
    s = cfg.solver
    assert (s.boundary, s.interface_row, s.relaxation_time) == ("penalty", "seen", np.inf)
    assert s.divergence_time == 0.0          # the paper's projection: div(u*) at every step
    assert s.divergence == "plain"           # eq. 3's divergence
    assert cfg.surface_tension.model == "csf"
    gas = cfg.phases["gas"]
    assert gas.nu == 0.0 and not gas.calibrate_mass and gas.density_kernel == "scene"
    assert [r.lattice for r in cfg.regions] == ["square", "square"]
    # a key the scene states wins over the preset
    cfg = config.from_dict(minimal(**{"scene.method": '"paper"', "solver.boundary": '"ghost"'}))
    assert cfg.solver.boundary == "ghost"


@pytest.mark.parametrize("path", sorted((ROOT / "config").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenes_state_physics_only(path):
    """No shipped scene overrides a method default: what they run is what a new scene gets."""
    raw = tomllib.loads(path.read_text())
    assert "solver" not in raw and "method" not in raw["scene"]
    assert not {"kernel", "h_factor"} & set(raw["scene"])
    assert all("lattice" not in r for r in raw.get("region", []))
    assert "model" not in raw.get("surface_tension", {})
    assert not {"calibrate_mass", "density_kernel"} & set(raw["phase"].get("gas", {}))


def names(cfg) -> list:
    return [m.name for m in build_models(cfg)]


def test_the_table_builds_the_models_a_scene_needs():
    planar = config.load(PLANAR)
    assert names(planar) == ["gas law", "interface row (bulk)", "wall pressure", "viscosity",
                             "liquid wall", "ghost boundary", "relaxation"]
    bubble = config.from_dict(minimal())      # no wall: no wall pressure; tension: the jump
    assert names(bubble) == ["gas law", "interface row (bulk)", "viscosity",
                             "surface tension (jump)", "ghost boundary", "relaxation"]
    grav = config.load(PLANAR, ("physics.gravity=[0.0, -1.0]", "shifting.coeff=0.1"))
    assert {"gravity", "shifting"} <= set(names(grav))
    paper = config.from_dict(minimal(**{"scene.method": '"paper"'}))
    assert names(paper) == ["gas law", "surface tension (body force)", "penalty boundary"]
    # every pair of the table is a pair of known kinds
    assert all({a, b} <= {"liquid", "gas", "wall", "ambient"} for a, b in INTERACTIONS)


def test_a_hook_a_model_lacks_is_never_called():
    sim = Simulation(config.load(PLANAR, ("time.t_end=0.1",)), MPI.COMM_SELF, [])
    assert [m.name for m in sim.hooks["after"]] == []          # no shifting: nothing after
    assert [m.name for m in sim.hooks["accel"]] == ["viscosity"]
    assert [m.name for m in sim.hooks["state"]] == ["gas law", "interface row (bulk)",
                                                    "wall pressure"]


def test_a_pair_without_a_treatment_is_refused_in_one_line(monkeypatch):
    """Every pair of today's phases has an entry; a pair the table lacks (here the liquid
    against a wall, its entry removed) is refused with one line naming the pair."""
    from cisph_par import LIQUID, PHASE_CODES, WALL
    from cisph_par.errors import InputError
    from cisph_par.physics import phases
    known = phases._KNOWN.copy()
    known[PHASE_CODES["liquid"], PHASE_CODES["wall"]] = False
    monkeypatch.setattr(phases, "_KNOWN", known)
    with pytest.raises(InputError, match="a liquid particle has a wall neighbour: no treatment"):
        phases.check_pairs(np.array([LIQUID, LIQUID]), np.array([LIQUID, WALL]))
    phases.check_pairs(np.array([LIQUID]), np.array([LIQUID]))


def test_every_pair_of_phases_has_a_treatment():
    kinds = ("liquid", "gas", "wall")
    assert all((a, b) in INTERACTIONS for a in kinds for b in kinds)


@pytest.mark.parametrize("tol,code", [(1e-9, 4), (1e9, 0)])
def test_run_exits_4_when_it_misses_the_declared_tolerance(tol, code, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", str(PLANAR), "--out", str(out), "--quiet", "--set", "time.t_end=1",
               "--set", "reference.window=[0.0, 1.0]", "--set", f"reference.tolerance={tol}"])
    assert rc == code
    summary = json.loads((out / "summary.json").read_text())
    assert bool(summary["missed_tolerance"]) == (code == 4)
    err = capsys.readouterr().err
    assert ("exceed reference.tolerance" in err) == (code == 4)
    # validate gives the same verdict on the finished run
    assert main(["validate", str(out)]) == code


def test_a_scene_chooses_its_diagnostics(tmp_path):
    scene = ROOT / "config" / "laplace_static.toml"
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--set", "scene.dx=0.1",
                 "--set", "time.t_end=0.2", "--set", 'output.diagnostics=["conservation"]',
                 "--set", 'reference.model="none"']) == 0
    header = (out / "series.csv").read_text().splitlines()[0].split(",")
    assert "mixing" in header and "R" not in header and "P_B" not in header
    assert "mixing" in json.loads((out / "summary.json").read_text())["diagnostics"]
    with pytest.raises(config.InputError, match="output.diagnostics"):
        config.load(scene, ('output.diagnostics=["conservation"]',))   # RP needs the bubble


def test_sweep_exits_4_when_a_run_misses_the_tolerance(tmp_path):
    rc = main(["sweep", str(PLANAR), "--dx", "0.1", "--out", str(tmp_path / "sw"), "--quiet",
               "--set", "time.t_end=1", "--set", "reference.window=[0.0, 1.0]",
               "--set", "reference.tolerance=1e-9"])
    assert rc == 4 and (tmp_path / "sw" / "sweep.md").is_file()


def test_the_divergence_form_is_checked():
    assert config.from_dict(minimal(**{"solver.divergence": '"corrected"'})).solver.divergence \
        == "corrected"
    with pytest.raises(config.InputError, match="solver.divergence"):
        config.from_dict(minimal(**{"solver.divergence": '"exact"'}))


def test_the_acoustic_limit_takes_its_own_courant_number():
    """``time.acoustic_cfl`` sets the gas's acoustic limit alone, ``cfl h / (c + u_max)``;
    unset, it is ``time.cfl``."""
    from types import SimpleNamespace
    from cisph_par.physics.gas import GasLaw
    for sets, cfl in (({}, 0.25), ({"time.acoustic_cfl": "0.4"}, 0.4),
                      ({"time.cfl": "0.1"}, 0.1)):
        cfg = config.from_dict(minimal(**sets))
        law = GasLaw(cfg.phases["gas"])
        sim = SimpleNamespace(cfg=cfg, h=0.13)
        assert law.dt_limits(sim, 1.0)["acoustic"] == pytest.approx(
            cfl * 0.13 / (cfg.phases["gas"].c + 1.0))


def test_divergence_time_is_capped_by_the_relaxation():
    """By dimension unless set (0 in 2D, 0.1 in 3D), and ``tau_d <= tau / 4``, which keeps the
    number-density relaxation critically damped or more."""
    from cisph_par.physics.phases import divergence_time
    assert divergence_time(config.from_dict(minimal())) == 0.0
    cube = config.load(ROOT / "config" / "spherical_rp_10.toml")
    assert divergence_time(cube) == 0.1
    set_2d = config.from_dict(minimal(**{"solver.divergence_time": "0.1"}))
    assert divergence_time(set_2d) == 0.1
    short = config.from_dict(minimal(**{"solver.relaxation_time": "0.2",
                                        "solver.divergence_time": "0.1"}))
    assert divergence_time(short) == pytest.approx(0.05)
    off = config.from_dict(minimal(**{"solver.relaxation_time": "inf",
                                      "solver.divergence_time": "0.3"}))
    assert divergence_time(off) == 0.3


def test_the_corrected_divergence_reaches_the_projection():
    """``solver.divergence = "corrected"`` hands the PPE the rows' correction matrices (not the
    identity next to the gas); ``"plain"`` hands it none."""
    from cisph_par.physics.model import StepState
    for form in ("plain", "corrected"):
        cfg = config.load(ROOT / "config" / "laplace_static.toml",
                          ("scene.dx=0.2", "time.settle=0.0", f'solver.divergence="{form}"'))
        sim = Simulation(cfg, MPI.COMM_SELF, [])
        st = StepState(sim.geom(), 0.01, sim.t)
        sim._state(st)
        st.vol = sim.parts.m / sim.parts.rho
        corrected = sim._source_terms(st)[2]
        if form == "plain":
            assert corrected is None
        else:
            dev = np.abs(corrected[sim.liq_rows] - np.eye(2)).max(axis=(1, 2))
            assert dev.max() > 0.05
