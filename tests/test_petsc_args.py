"""PETSc options on the command line (issue "never lose a run", item 8): a misspelt option is
named, a negative value reaches PETSc, an iteration count PETSc would wrap is refused, and a
solve that stops without a convergence test is checked by its true residual.

Each case is its own process: PETSc reads its command line once, at start-up."""
import subprocess
import sys

import pytest

from test_faults import ENV, ROOT

RUN = [sys.executable, "-m", "cisph_par", "run", "config/planar_rp_1000.toml", "--overwrite",
       "--set", "scene.dx=0.2", "--set", "time.t_end=0.05", "--quiet"]


def _run(tmp_path, *petsc):
    p = subprocess.run(RUN + ["--out", str(tmp_path / "run"), *petsc], capture_output=True,
                       text=True, cwd=ROOT, env=ENV, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in p.stderr and len(lines) <= 1, p.stderr
    return p.returncode, lines[0] if lines else ""


def test_a_misspelt_option_is_named(tmp_path):
    rc, line = _run(tmp_path, "-ppe_ksp_rtoll", "1e-1", "-ppe_ksp_rtol", "1e-6")
    assert rc == 0
    assert line == ("cisph_par: warning: PETSc option(s) not used by any solver: -ppe_ksp_rtoll "
                    "1e-1 (misspelt, or for a solver part this run does not use)")


def test_a_negative_value_goes_to_petsc(tmp_path):
    rc, line = _run(tmp_path, "-ppe_pc_gamg_threshold", "-1")
    assert (rc, line) == (0, "")            # read by GAMG, not refused by argparse


def test_max_it_that_petsc_would_wrap_is_refused(tmp_path):
    rc, line = _run(tmp_path, "-ppe_ksp_max_it", "4294967297")
    assert rc == 2
    assert line == ("cisph_par: error: -ppe_ksp_max_it 4294967297: more than this PETSc's "
                    "integers hold (2147483647); PETSc would read it as 1")


@pytest.mark.parametrize("petsc, rc", [
    (("-ppe_ksp_type", "richardson", "-ppe_ksp_norm_type", "none", "-ppe_ksp_max_it", "5"), 3),
    (("-ppe_ksp_type", "preonly", "-ppe_pc_type", "jacobi"), 3),
    (("-ppe_ksp_type", "preonly", "-ppe_pc_type", "lu"), 0)])
def test_a_solve_without_a_convergence_test_is_checked(tmp_path, petsc, rc):
    got, line = _run(tmp_path, *petsc)
    assert got == rc, line
    if rc:
        assert line.startswith("cisph_par: error: PPE solver did not converge at step 0: it "
                               "stopped after") and "true residual" in line, line
