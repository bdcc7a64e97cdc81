"""A run that fails safely (DESIGN.md, contracts): what a user sees when it is stopped, breaks
or is killed, and when a restart is given the wrong file.

- SIGTERM mid-run (serial; under ``mpirun -n 2`` to one rank; SIGUSR1 to ``mpirun``): a
  checkpoint, exit 0, one line saying how to resume; the printed command completes the run and
  the series equals an uninterrupted run's, row for row.
- A NaN planted in a liquid velocity: exit 3, one line naming step, time, rank and particle id;
  the last good checkpoint stays readable.
- SIGKILL in the middle of a checkpoint write, or of a fields write: the previous checkpoint
  restarts the run, and the series and the fields file come out as if nothing happened.
- ``--restart`` with a missing, corrupt or foreign checkpoint: exit 2, one line from rank 0, no
  traceback, nothing in the run directory changed (serial and ``mpirun -n 2``).

Faults are planted from outside: a ``python -c`` wrapper monkeypatches a function and then calls
:func:`cisph_par.cli.main` (as tests/test_abort.py does); the physics has no test hooks. The
scene is the coarse planar bubble (dx = 0.2, 160 particles) run to t = 0.6.
"""
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

import cisph_par.io as cio
from cisph_par.cli import main
from cisph_par.config import dumps
from cisph_par.particles import Particles

ROOT = Path(__file__).resolve().parent.parent
SCENE = "config/planar_rp_1000.toml"
T_END = 0.6
COMMON = ["--set", "scene.dx=0.2", "--set", "time.output_interval=0.05",
          "--set", "output.checkpoint_interval=0.2", "--set", "solver.rtol=1e-12", "--quiet"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_mpi_yield_when_idle="1", PYTHONPATH=str(ROOT / "src"))
MPIRUN = ["mpirun", "--oversubscribe", "-n", "2"]
needs_mpirun = pytest.mark.skipif(shutil.which("mpirun") is None, reason="needs mpirun")


def run_args(out, *extra, t_end=T_END) -> list:
    return ["run", SCENE, "--out", str(out), "--set", f"time.t_end={t_end}", *COMMON, *extra]


def cisph(args, mpi=False) -> list:
    return (MPIRUN if mpi else []) + [sys.executable, "-m", "cisph_par", *args]


def wrapped(code: str, *argv, mpi=False) -> list:
    return (MPIRUN if mpi else []) + [sys.executable, "-c", code, *map(str, argv)]


def run(cmd, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=ENV,
                          timeout=timeout)


def series(path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True)


def field_times(out) -> list:
    import h5py
    with h5py.File(out / "fields.h5", "r") as f:
        return sorted(float(g.attrs["t"]) for g in f.values() if isinstance(g, h5py.Group))


def assert_same_run(out, ref, rtol=1e-10, rtol_ke=1e-10) -> None:
    """The series and fields of ``out`` are those of the uninterrupted reference run."""
    a, b = series(ref / "series.csv"), series(out / "series.csv")
    assert len(b) == len(a), (b["t"], a["t"])       # no duplicate, no missing row
    assert np.allclose(b["t"], a["t"], rtol=0, atol=1e-12)
    assert b["t"][-1] == pytest.approx(T_END, abs=1e-12)
    for col, tol in (("R", rtol), ("P_B", rtol), ("kinetic_energy", rtol_ke)):
        assert abs(b[col][-1] - a[col][-1]) <= tol * abs(a[col][-1]), col
    assert np.allclose(field_times(out), a["t"], rtol=0, atol=1e-12)
    assert (out / "fields.xdmf").read_text().count("<Time ") == len(a)
    assert not list(out.glob("*.tmp"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted serial run (in-process: no start-up cost)."""
    out = tmp_path_factory.mktemp("faults") / "reference"
    assert main(run_args(out)) == 0
    return out


# ---------------------------------------------------------------------------------- signals
def _children(pid: int) -> list:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _interrupt(out, cmd, send) -> tuple:
    """Start ``cmd``, wait for 2 series rows past t = 0, call ``send(proc)``; (stdout, stderr)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, env=ENV)
    csv = out / "series.csv"
    deadline = time.monotonic() + 90
    while proc.poll() is None and time.monotonic() < deadline:
        if csv.is_file() and csv.read_text().count("\n") >= 3:
            send(proc)
            break
        time.sleep(0.01)
    stdout, stderr = proc.communicate(timeout=90)
    return proc.returncode, stdout, stderr


def _signal_one_rank(proc) -> None:
    ranks = []
    while not ranks:
        ranks = [p for p in _children(proc.pid)
                 if b"cisph_par" in Path(f"/proc/{p}/cmdline").read_bytes()]
    os.kill(ranks[-1], signal.SIGTERM)   # one rank is enough: the stop flag is or-reduced


def _check_stopped(rc, stdout, stderr, out) -> list:
    """The stop contract; returns the resume command printed."""
    assert rc == 0, stderr
    assert "Traceback" not in stderr
    lines = [ln for ln in stdout.splitlines() if "Resume with:" in ln]
    assert len(lines) == 1 and lines[0].startswith("stopped by signal at t = "), stdout
    meta = cio.checkpoint_meta(str(out / "checkpoint.h5"))
    assert 0 < meta["t"] < T_END
    assert series(out / "series.csv")["t"][-1] <= meta["t"]
    assert not list(out.glob("*.tmp"))
    return shlex.split(lines[0].split("Resume with: ", 1)[1])


def test_sigterm_serial_checkpoints_and_resumes(tmp_path, reference):
    out = tmp_path / "run"
    rc, stdout, stderr = _interrupt(out, cisph(run_args(out)),
                                    lambda p: p.send_signal(signal.SIGTERM))
    cmd = _check_stopped(rc, stdout, stderr, out)
    assert cmd[:4] == ["python", "-m", "cisph_par", "run"] and "--restart" in cmd
    done = run([sys.executable] + cmd[1:])          # the printed command, as it is
    assert done.returncode == 0 and not done.stderr, done.stderr
    assert_same_run(out, reference)


@needs_mpirun
def test_sigterm_to_one_rank_under_mpirun(tmp_path, reference):
    out = tmp_path / "run"
    rc, stdout, stderr = _interrupt(out, cisph(run_args(out), mpi=True), _signal_one_rank)
    cmd = _check_stopped(rc, stdout, stderr, out)
    assert cmd[:3] == ["mpirun", "-n", "2"] and cmd[3] == "python"
    done = run(MPIRUN + [sys.executable] + cmd[4:])
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    # 2 ranks against the serial reference: the same to round-off (KE is a small difference)
    assert_same_run(out, reference, rtol=1e-10, rtol_ke=1e-8)


@needs_mpirun
def test_sigusr1_to_mpirun_stops_cleanly(tmp_path):
    """OpenMPI forwards SIGUSR1 to the ranks as it is (a SIGTERM to mpirun is followed by
    SIGKILL after 1 s and mpirun exits 1 whatever the ranks do)."""
    out = tmp_path / "run"
    rc, stdout, stderr = _interrupt(out, cisph(run_args(out), mpi=True),
                                    lambda p: p.send_signal(signal.SIGUSR1))
    _check_stopped(rc, stdout, stderr, out)
    fields, _ = cio.load_checkpoint(MPI.COMM_SELF, str(out / "checkpoint.h5"))
    assert len(fields["gid"]) == 160


# ---------------------------------------------------------------------------------- a NaN
PLANT_NAN = """
import sys
import numpy as np
from cisph_par import LIQUID
import cisph_par.integrator as integ
AT_STEP = int(sys.argv[2])
sims, real_init, real_acc = [], integ.Simulation.__init__, integ.liquid_pressure_accel
def init(self, *a, **k):
    sims.append(self)
    real_init(self, *a, **k)
def acc(*a, **k):
    out, sim = real_acc(*a, **k), sims[-1]
    if sim.step_no == AT_STEP:          # during step AT_STEP + 1
        from mpi4py import MPI
        parts, n = sim.parts, sim.parts.n_owned
        liq = np.flatnonzero(parts.phase[:n] == LIQUID)
        top = sim.comm.allreduce(int(parts.gid[liq].max()) if len(liq) else -1, op=MPI.MAX)
        mine = liq[parts.gid[liq] == top]
        if len(mine):
            out[mine[0]] = np.nan
            print(f"PLANTED gid {top} rank {sim.comm.rank}", flush=True)
    return out
integ.Simulation.__init__, integ.liquid_pressure_accel = init, acc
from cisph_par.cli import main
sys.exit(main(sys.argv[3:]))
"""


@needs_mpirun
def test_planted_nan_exits_3_naming_it_and_keeps_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    at = 40                             # t ~ 0.5: after the checkpoints at t = 0.2 and 0.4
    p = run(wrapped(PLANT_NAN, at, *run_args(out), mpi=True))
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1, p.stderr                  # rank 0 only, one line
    gid, rank = re.search(r"PLANTED gid (\d+) rank (\d)", p.stdout).groups()
    m = re.fullmatch(r"cisph_par: error: run became unstable at step (\d+), t = (\S+): "
                     r"non-finite velocity or pressure \(rank (\d), particle id (\d+), "
                     r"x = \[.*\]\)", err[0])
    assert m, err[0]
    assert (int(m[1]), m[3], m[4]) == (at + 1, rank, gid)
    t_bad = float(m[2])
    meta = cio.checkpoint_meta(str(out / "checkpoint.h5"))
    assert 0.2 <= meta["t"] < t_bad and meta["step"] <= at
    fields, _ = cio.load_checkpoint(MPI.COMM_SELF, str(out / "checkpoint.h5"))
    assert np.all(np.isfinite(fields["v"])) and np.all(np.isfinite(fields["p"]))
    ser = series(out / "series.csv")
    assert ser["t"][-1] < t_bad and np.all(np.isfinite(ser["R"]))
    assert not list(out.glob("*.tmp"))


# ---------------------------------------------------------------------------------- SIGKILL
KILL_IN_CHECKPOINT = """
import os, signal, sys
import cisph_par.io as cio
import cisph_par.io.checkpoint as ck
calls = {"save": 0, "rows": 0}
real_save, real_rows = cio.save_checkpoint, ck.write_rows
def save(*a, **k):
    calls["save"] += 1
    return real_save(*a, **k)
def rows(*a, **k):
    real_rows(*a, **k)
    if calls["save"] == 2:
        calls["rows"] += 1
        if calls["rows"] == 3:          # the .tmp holds 3 fields' data, no complete metadata
            os.kill(os.getpid(), signal.SIGKILL)
cio.save_checkpoint, ck.write_rows = save, rows
from cisph_par.cli import main
sys.exit(main(sys.argv[1:]))
"""

KILL_IN_FIELDS = """
import os, signal, sys
import cisph_par.io.fields as fw
calls = {"write": 0, "rows": 0}
real_write, real_rows = fw.FieldWriter.write, fw.write_rows
def write(*a, **k):
    calls["write"] += 1
    return real_write(*a, **k)
def rows(*a, **k):
    real_rows(*a, **k)
    if calls["write"] == 6:             # the output at t = 0.25, after the checkpoint at 0.2
        calls["rows"] += 1
        if calls["rows"] == 2:
            os.kill(os.getpid(), signal.SIGKILL)
fw.FieldWriter.write, fw.write_rows = write, rows
from cisph_par.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_sigkill_during_checkpoint_write_keeps_the_previous_one(tmp_path, reference):
    out = tmp_path / "run"
    p = run(wrapped(KILL_IN_CHECKPOINT, *run_args(out)))
    assert p.returncode == -signal.SIGKILL, p.stderr
    tmp = out / "checkpoint.h5.tmp"
    assert tmp.is_file() and tmp.stat().st_size > 0     # killed half way through
    ck = str(out / "checkpoint.h5")
    assert cio.checkpoint_meta(ck)["t"] == pytest.approx(0.2)
    assert main(run_args(out, "--restart", ck)) == 0
    assert_same_run(out, reference)


def test_sigkill_during_fields_write_then_restart(tmp_path, reference):
    out = tmp_path / "run"
    p = run(wrapped(KILL_IN_FIELDS, *run_args(out)))
    assert p.returncode == -signal.SIGKILL, p.stderr
    ck = str(out / "checkpoint.h5")
    assert cio.checkpoint_meta(ck)["t"] == pytest.approx(0.2)
    assert main(run_args(out, "--restart", ck)) == 0
    assert_same_run(out, reference)


# ---------------------------------------------------------------------------------- bad restarts
def _bad_checkpoints(d: Path) -> dict:
    """name -> checkpoint path: missing, corrupt, of another scene, of this scene at another dx."""
    d.mkdir(parents=True, exist_ok=True)
    corrupt = d / "corrupt.h5"
    corrupt.write_bytes(np.random.default_rng(5).bytes(5000))
    raw = tomllib.loads((ROOT / SCENE).read_text())
    parts = Particles(2, {"x": np.zeros((4, 2)), "v": np.zeros((4, 2)), "p": np.zeros(4),
                          "gid": np.arange(4, dtype=np.int64)})
    other = dict(tomllib.loads((ROOT / "config/planar_rp_100.toml").read_text()))
    cio.save_checkpoint(MPI.COMM_SELF, str(d / "other_scene.h5"), parts,
                        {"t": 0.1, "step": 3, "scene": other["scene"]["name"],
                         "scene_toml": dumps(other)})
    raw["scene"]["dx"] = 0.1                        # the runs below use 0.2
    cio.save_checkpoint(MPI.COMM_SELF, str(d / "other_dx.h5"), parts,
                        {"t": 0.1, "step": 3, "scene": raw["scene"]["name"],
                         "scene_toml": dumps(raw)})
    return {"missing": d / "missing.h5", "corrupt": corrupt, "other_scene": d / "other_scene.h5",
            "other_dx": d / "other_dx.h5"}


EXPECT = {"missing": "no such file", "corrupt": "not a valid checkpoint",
          "other_scene": "checkpoint of scene 'planar_rp_100', not of 'planar_rp_1000'",
          "other_dx": "checkpoint of another scene: scene.dx is 0.1 there, 0.2 here"}


def _run_dir_snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_bad_restart_serial_exit_2_one_line_nothing_touched(tmp_path, reference, capsys):
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    before = _run_dir_snapshot(out)
    for name, path in _bad_checkpoints(tmp_path / "bad").items():
        assert main(run_args(out, "--restart", str(path))) == 2, name
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert len(err) == 1 and not cap.out, (name, cap)
        assert err[0].startswith(f"cisph_par: error: {path}: ") and EXPECT[name] in err[0], err
    assert _run_dir_snapshot(out) == before


BAD_RESTARTS = """
import sys
from mpi4py import MPI
from cisph_par.cli import main
out, common = sys.argv[1], sys.argv[2:]
for arg in ("missing", "corrupt", "other_scene", "other_dx"):
    rc = main(["run", "config/planar_rp_1000.toml", "--out", out, "--restart",
               out + "/../bad/" + arg + ".h5"] + common)
    if MPI.COMM_WORLD.rank == 0:
        print("RC", arg, rc, flush=True)
"""


@needs_mpirun
def test_bad_restart_under_mpirun_exit_2_one_line_from_rank_0(tmp_path, reference):
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    before = _run_dir_snapshot(out)
    _bad_checkpoints(tmp_path / "bad")
    p = run(wrapped(BAD_RESTARTS, out, "--set", f"time.t_end={T_END}", *COMMON, mpi=True))
    assert p.returncode == 0, p.stderr
    assert re.findall(r"RC (\w+) (\d+)", p.stdout) == [(k, "2") for k in EXPECT]
    err = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr and len(err) == len(EXPECT), p.stderr
    for line, (name, what) in zip(err, EXPECT.items()):
        assert line.startswith("cisph_par: error: ") and what in line, (name, line)
    assert _run_dir_snapshot(out) == before
