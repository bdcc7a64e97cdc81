"""The run directory: a run refuses one that holds another run unless ``--overwrite`` (which
removes the old run's files first) or a ``--restart`` of that run's own checkpoint (the run id
in ``DIR/run_id`` and in the checkpoint's meta must agree); a run locks its directory, so a
second run into it at the same time fails at once. Exit 2 and one line, on one rank and under
mpirun."""
from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cisph_par import io as cio     # before h5py: it loads h5py with MPI support
import h5py  # noqa: E402
from cisph_par.cli import main
from cisph_par.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SCENE = "config/planar_rp_1000.toml"
COMMON = ["--set", "scene.dx=0.2", "--set", "time.output_interval=0.05",
          "--set", "output.checkpoint_interval=0.05", "--quiet"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_mpi_yield_when_idle="1", PYTHONPATH=str(ROOT / "src"))
MPIRUN = ["mpirun", "-q", "--oversubscribe", "-n", "2"]
needs_mpirun = pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")


def run_args(out, *extra, t_end=0.1) -> list:
    return ["run", SCENE, "--out", str(out), "--set", f"time.t_end={t_end}", *COMMON, *extra]


def snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != ".lock"}


def one_error_line(capsys) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cisph_par: error: "), cap
    return err[0]


@pytest.fixture(autouse=True)
def _in_root(monkeypatch):
    monkeypatch.chdir(ROOT)


def _fail_in_simulation(monkeypatch):
    import cisph_par.integrator as integ

    def boom(*a, **k):
        raise InputError("boom: failed before the first checkpoint")
    monkeypatch.setattr(integ, "Simulation", boom)


def _strip_run_id(ck: Path) -> None:
    with h5py.File(ck, "r+") as f:
        meta = json.loads(f.attrs["meta"])
        meta.pop("run_id", None)
        f.attrs["meta"] = json.dumps(meta, sort_keys=True)
    from mpi4py import MPI

    from cisph_par.io.checkpoint import _seal
    _seal(MPI.COMM_SELF, str(ck))       # as an older version would have written it, sealed


# ------------------------------------------------------------------- 2: an existing run directory
def test_rerun_into_a_run_directory_is_refused_and_leaves_it_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run_args(out)) == 0
    capsys.readouterr()
    before = snapshot(out)
    assert main(run_args(out, t_end=0.15)) == 2
    line = one_error_line(capsys)
    assert str(out) in line and "--overwrite" in line and "--restart" in line, line
    assert snapshot(out) == before


def test_overwrite_removes_the_old_run_files_only(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run_args(out)) == 0
    old_id = (out / "run_id").read_text()
    (out / "notes.txt").write_text("mine")
    (out / "validation.json").write_text("{}")      # validate's, from the old run
    assert main(run_args(out, "--overwrite", t_end=0.05)) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert not (out / "validation.json").exists()
    assert (out / "run_id").read_text() != old_id
    rows = (out / "series.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2, rows                 # header, t = 0 and 0.05: nothing of the old
    assert json.loads((out / "summary.json").read_text())["t_end"] == pytest.approx(0.05)
    meta = cio.checkpoint_meta(str(out / "checkpoint.h5"))
    assert meta["run_id"] == (out / "run_id").read_text().strip()


def test_overwrite_that_dies_early_leaves_no_old_state_to_splice(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    assert main(run_args(out)) == 0
    with monkeypatch.context() as m:
        _fail_in_simulation(m)
        assert main(run_args(out, "--overwrite")) == 2
    capsys.readouterr()
    assert not (out / "checkpoint.h5").exists() and not (out / "series.csv").exists()
    assert main(run_args(out, "--restart", str(out / "checkpoint.h5"), t_end=0.2)) == 2
    assert "no such file" in one_error_line(capsys)


def test_overwrite_with_restart_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run_args(out, "--overwrite", "--restart", str(out / "checkpoint.h5"))) == 2
    assert "--overwrite and --restart" in one_error_line(capsys)


def test_restart_refuses_the_checkpoint_of_another_run(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(run_args(a)) == 0 and main(run_args(b)) == 0
    capsys.readouterr()
    before = snapshot(a)
    assert main(run_args(a, "--restart", str(b / "checkpoint.h5"), t_end=0.2)) == 2
    line = one_error_line(capsys)
    assert "checkpoint of run" in line and str(a) in line, line
    assert snapshot(a) == before
    # its own checkpoint is fine
    assert main(run_args(a, "--restart", str(a / "checkpoint.h5"), t_end=0.15)) == 0
    assert json.loads((a / "summary.json").read_text())["t_end"] == pytest.approx(0.15)


def test_older_checkpoint_without_run_id_only_into_a_directory_without_one(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(run_args(out)) == 0
    capsys.readouterr()
    ck = out / "checkpoint.h5"
    _strip_run_id(ck)
    assert main(run_args(out, "--restart", str(ck), t_end=0.15)) == 2
    assert "without a run id" in one_error_line(capsys)
    (out / "run_id").unlink()                        # an older run: neither has an id
    assert main(run_args(out, "--restart", str(ck), t_end=0.15)) == 0
    assert not (out / "run_id").exists()
    assert json.loads((out / "summary.json").read_text())["t_end"] == pytest.approx(0.15)


def test_sweep_refuses_an_existing_sweep_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", SCENE, "--dx", "0.2", "--out", str(out), "--set", "time.t_end=0.05",
            "--set", "time.output_interval=0.05", "--quiet"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    line = one_error_line(capsys)
    assert "dx0.2" in line and "--overwrite" in line, line
    assert main(args + ["--overwrite"]) == 0


def test_sweep_over_the_courant_number_tabulates_each_run(tmp_path):
    """``--cfl`` adds one run per Courant number (``time.cfl``), each in its own directory,
    and the table a row for each, with its steps (the PPE solves) and KSP iterations
    (single-rate here: with sub-steps the liquid's own limits, not ``cfl``, set its step)."""
    out = tmp_path / "sweep"
    assert main(["sweep", SCENE, "--dx", "0.2", "--cfl", "0.25,0.5", "--out", str(out),
                 "--set", "time.t_end=0.1", "--set", "time.output_interval=0.1",
                 "--set", "time.substeps=1", "--quiet"]) == 0
    rows = json.loads((out / "sweep.json").read_text())
    assert [r["cfl"] for r in rows] == [0.25, 0.5]
    assert (out / "dx0.2_cfl0.25" / "summary.json").is_file()
    assert rows[0]["steps"] > rows[1]["steps"] > 0          # the larger step takes fewer
    assert all(r["ksp_its"] > 0 for r in rows)
    text = (out / "sweep.md").read_text()
    assert "KSP its/solve" in text and "| 0.5 |" in text


def test_sweep_over_the_substeps_counts_liquid_and_gas_steps(tmp_path):
    """``--substeps`` adds one run per cap on the gas's sub-steps: more sub-steps, fewer PPE
    solves for about the same number of gas steps."""
    out = tmp_path / "sweep"
    assert main(["sweep", SCENE, "--dx", "0.2", "--substeps", "1,4", "--out", str(out),
                 "--set", "time.t_end=0.6", "--set", "time.output_interval=0.6",
                 "--quiet"]) == 0
    one, four = json.loads((out / "sweep.json").read_text())
    assert (one["substeps"], four["substeps"]) == (1, 4)
    assert one["gas_steps"] == one["steps"] and four["gas_steps"] > four["steps"]
    assert 3.5 * four["steps"] <= one["steps"] <= 4.5 * four["steps"] + 1
    assert abs(four["gas_steps"] / one["gas_steps"] - 1) < 0.1
    assert (out / "dx0.2_substeps4" / "summary.json").is_file()
    assert "gas steps" in (out / "sweep.md").read_text()


# ----------------------------------------------------------------------- 3: the run directory lock
def test_a_locked_run_directory_is_refused_at_once(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)      # "another run"
        assert main(run_args(out)) == 2
        line = one_error_line(capsys)
        assert f"another run is using {out}" in line, line
        assert snapshot(out) == {}
    finally:
        os.close(fd)


def test_the_lock_is_released_after_an_error(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    with monkeypatch.context() as m:
        _fail_in_simulation(m)
        assert main(run_args(out)) == 2
    fd = os.open(out / ".lock", os.O_RDWR)      # the run took it: the file is there
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(fd)
    assert main(run_args(out, "--overwrite")) == 0


def _locked(path: Path) -> bool:
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def test_two_runs_into_one_directory_at_once(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cisph_par"]
    first = subprocess.Popen(cmd + run_args(out, t_end=1.0), cwd=ROOT, env=ENV,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _locked(out / ".lock"):
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        second = subprocess.run(cmd + run_args(out, "--overwrite"), cwd=ROOT, env=ENV,
                                capture_output=True, text=True, timeout=60)
        assert first.poll() is None                  # it was refused while the first ran
        err = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(err) == 1, second.stderr
        assert f"another run is using {out}" in err[0]
        _, ferr = first.communicate(timeout=300)
        assert first.returncode == 0, ferr
    finally:
        if first.poll() is None:
            first.kill()
    s = json.loads((out / "summary.json").read_text())
    assert s["t_end"] == pytest.approx(1.0)


# ------------------------------------------------------------------------------- under mpirun
CASES = """
import sys
from mpi4py import MPI
from cisph_par.cli import main
common = sys.argv[1:]
for name, out, extra in [("existing", "{a}", []), ("locked", "{locked}", []),
                         ("foreign", "{a}", ["--restart", "{b}/checkpoint.h5"]),
                         ("own", "{a}", ["--restart", "{a}/checkpoint.h5"]),
                         ("overwrite", "{b}", ["--overwrite"])]:
    rc = main(["run", "config/planar_rp_1000.toml", "--out", out] + common + extra)
    if MPI.COMM_WORLD.rank == 0:
        print("RC", name, rc, flush=True)
"""


@needs_mpirun
def test_refusals_under_mpirun_exit_2_one_line_no_hang(tmp_path):
    a, b, locked = tmp_path / "a", tmp_path / "b", tmp_path / "locked"
    assert main(run_args(a)) == 0 and main(run_args(b)) == 0
    locked.mkdir()
    fd = os.open(locked / ".lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        code = CASES.format(a=a, b=b, locked=locked)
        p = subprocess.run(MPIRUN + [sys.executable, "-c", code, "--set", "time.t_end=0.15",
                                     *COMMON], cwd=ROOT, env=ENV, capture_output=True,
                           text=True, timeout=300)
    finally:
        os.close(fd)
    assert p.returncode == 0, p.stderr
    assert re.findall(r"RC (\w+) (\d+)", p.stdout) == [
        ("existing", "2"), ("locked", "2"), ("foreign", "2"), ("own", "0"), ("overwrite", "0")]
    err = p.stderr.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("cisph_par: error: ") for e in err), p.stderr
    assert "--overwrite" in err[0] and "another run is using" in err[1]
    assert "checkpoint of run" in err[2]
