"""A run that fails safely (README, "Errors and exit codes"): what a user sees when it is stopped, breaks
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
import json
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
# single-rate (the scene sub-steps the gas): the planted faults count liquid steps
COMMON = ["--set", "scene.dx=0.2", "--set", "time.output_interval=0.05",
          "--set", "output.checkpoint_interval=0.2", "--set", "solver.rtol=1e-12",
          "--set", "time.substeps=1", "--quiet"]
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_mpi_yield_when_idle="1", PYTHONPATH=str(ROOT / "src"))
MPIRUN = ["mpirun", "-q", "--oversubscribe", "-n", "2"]  # -q: no OpenMPI banner on exit != 0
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


# every series column but wall_time is a function of the run's state: all are compared, row
# for row, each to a tolerance relative to the column's largest magnitude (some columns, such
# as the liquid volume drift or the roughness, sit at round-off around 0)
# (ksp_its is compared only between runs on the same number of ranks: the preconditioner,
# GAMG, depends on the partition)
SKIP_COLUMNS = ("wall_time",)
EXACT_COLUMNS = ("step",)


def assert_same_series(a, b, rtol=1e-10, rtol_ke=1e-10, atol=1e-12, same_ranks=True) -> None:
    """Series ``b`` equals ``a`` row for row in every deterministic column."""
    assert a.dtype.names == b.dtype.names
    assert len(b) == len(a), (b["t"], a["t"])       # no duplicate, no missing row
    assert np.allclose(b["t"], a["t"], rtol=0, atol=1e-12)
    for col in a.dtype.names:
        if col in SKIP_COLUMNS or (col == "ksp_its" and not same_ranks):
            continue
        if col in EXACT_COLUMNS:
            assert np.array_equal(a[col], b[col]), (col, a[col], b[col])
            continue
        tol = (rtol_ke if col == "kinetic_energy" else rtol) * np.max(np.abs(a[col])) + atol
        bad = np.flatnonzero(~(np.abs(b[col] - a[col]) <= tol))
        assert bad.size == 0, (col, a["t"][bad], a[col][bad], b[col][bad])


def assert_same_run(out, ref, rtol=1e-10, rtol_ke=1e-10, same_ranks=True) -> None:
    """The series and fields of ``out`` are those of the uninterrupted reference run."""
    a, b = series(ref / "series.csv"), series(out / "series.csv")
    assert_same_series(a, b, rtol, rtol_ke, same_ranks=same_ranks)
    assert b["t"][-1] == pytest.approx(T_END, abs=1e-12)
    assert np.allclose(field_times(out), a["t"], rtol=0, atol=1e-12)
    assert (out / "fields.xdmf").read_text().count("<Time ") == len(a)
    assert not list(out.glob("*.tmp"))
    # the errors in summary.json are over the whole series, not only the part after a restart
    ea = json.loads((ref / "summary.json").read_text())["errors"]
    eb = json.loads((out / "summary.json").read_text())["errors"]
    assert eb["covered"] == ea["covered"] and eb["n"] == ea["n"] == len(a)
    assert eb["e_P_2"] == pytest.approx(ea["e_P_2"], rel=1e-6)


MEASURED_WALL = {}          # run directory -> seconds this process measured around main()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted serial run (in-process: no start-up cost)."""
    out = tmp_path_factory.mktemp("faults") / "reference"
    t0 = time.perf_counter()
    assert main(run_args(out)) == 0
    MEASURED_WALL[out] = time.perf_counter() - t0
    return out


def test_summary_has_step_timers_output_time_and_ksp_mean(reference):
    s = json.loads((reference / "summary.json").read_text())
    tm = s["timing"]
    named = ("neighbours", "ppe_assembly", "ppe_solve", "surface_tension", "shifting",
             "gas_substeps")
    assert set(tm) == set(named) | {"rest", "total"}
    # the parts this scene runs take time; the ones it does not run (no surface tension, no
    # shifting in the planar scene) take none
    assert all(tm[k] > 0 for k in ("neighbours", "ppe_assembly", "ppe_solve"))
    assert tm["surface_tension"] == 0 and tm["shifting"] == 0 and tm["gas_substeps"] == 0
    # the named parts are parts of the step: together no more than the step's total (a part
    # timed twice, or outside the step, breaks this); "rest" is the remainder
    assert sum(tm[k] for k in named) <= tm["total"] * (1 + 1e-9)
    assert tm["rest"] >= -1e-9 * tm["total"]
    # the step total lies between the first and the last series row, which also hold the
    # output time there (a factor 2 for the start-up and the outputs after the last row); the
    # run's wall time is no more than what this process measured around the run
    ser = series(reference / "series.csv")
    span = ser["wall_time"][-1] - ser["wall_time"][0]
    assert 0.5 * (span - s["output_time_s"]) <= tm["total"] <= span
    assert 0 < s["output_time_s"] < s["wall_time_s"] <= MEASURED_WALL[reference]
    steps = np.diff(ser["step"])                    # each row: mean KSP its since the last one
    assert s["ksp_its_mean"] == pytest.approx(np.sum(ser["ksp_its"][1:] * steps) / np.sum(steps))
    assert s["steps_this_run"] == s["steps"] == ser["step"][-1]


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
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if csv.is_file() and csv.read_text().count("\n") >= 3:
                send(proc)
                break
            time.sleep(0.01)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:             # never leave a run behind on a failed test
            proc.kill()
            proc.communicate()
    return proc.returncode, stdout, stderr


def _signal_one_rank(proc) -> None:
    """SIGTERM to one rank process of ``mpirun`` (its children running cisph_par)."""
    def cmdline(pid):
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return b""
    ranks = [p for p in _children(proc.pid) if b"cisph_par" in cmdline(p)]
    assert len(ranks) == 2, ranks           # series rows exist: both ranks are running
    os.kill(ranks[-1], signal.SIGTERM)      # one rank is enough: the stop flag is or-reduced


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
    # the interpreter as it was run (not a bare "python", which may not exist or be another)
    assert cmd[:4] == [sys.executable, "-m", "cisph_par", "run"] and "--restart" in cmd
    done = run(cmd)                                 # the printed command, as it is
    assert done.returncode == 0 and not done.stderr, done.stderr
    assert_same_run(out, reference)


@needs_mpirun
def test_sigterm_to_one_rank_under_mpirun(tmp_path, reference):
    out = tmp_path / "run"
    rc, stdout, stderr = _interrupt(out, cisph(run_args(out), mpi=True), _signal_one_rank)
    cmd = _check_stopped(rc, stdout, stderr, out)
    # mpirun's own options kept (--oversubscribe is needed on this 2-core machine)
    assert cmd[:len(MPIRUN) + 1] == MPIRUN + [sys.executable], cmd
    done = run(cmd)                                 # the printed command, as it is
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    # 2 ranks against the serial reference: the same to round-off (KE is a small difference)
    assert_same_run(out, reference, rtol=1e-10, rtol_ke=1e-8, same_ranks=False)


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
# planted in one liquid velocity at the end of a step, just before the step's own check
PLANT_NAN = """
import sys
import numpy as np
from cisph_par import LIQUID
from cisph_par.integrator import Simulation
AT_STEP = int(sys.argv[1])
real_check = Simulation._after_step
def check(self):                        # the step's update is done, its check not yet
    if self.step_no == AT_STEP:
        from mpi4py import MPI
        parts, n = self.parts, self.parts.n_owned
        liq = np.flatnonzero(parts.phase[:n] == LIQUID)
        top = self.comm.allreduce(int(parts.gid[liq].max()) if len(liq) else -1, op=MPI.MAX)
        mine = liq[parts.gid[liq] == top]
        if len(mine):
            parts.v[mine[0], 1] = np.nan
            print(f"PLANTED gid {top} rank {self.comm.rank}", flush=True)
    return real_check(self)
Simulation._after_step = check
from cisph_par.cli import main
sys.exit(main(sys.argv[2:]))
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
    assert (int(m[1]), m[3], m[4]) == (at, rank, gid)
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
        if calls["rows"] == 2:          # metadata on disk: a group with 2 of its 6 datasets
            a[1].file.flush()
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
    import h5py
    out = tmp_path / "run"
    p = run(wrapped(KILL_IN_FIELDS, *run_args(out)))
    assert p.returncode == -signal.SIGKILL, p.stderr
    with h5py.File(out / "fields.h5", "r") as f:       # the torn output is there, incomplete
        torn = [g for g in f.values() if isinstance(g, h5py.Group) and len(g) < 6]
        assert len(torn) == 1 and torn[0].attrs["t"] == pytest.approx(0.25)
    ck = str(out / "checkpoint.h5")
    assert cio.checkpoint_meta(ck)["t"] == pytest.approx(0.2)
    assert main(run_args(out, "--restart", ck)) == 0
    assert_same_run(out, reference)


# ---------------------------------------------------------------------------------- bad input
def _bad_inputs(d: Path) -> dict:
    """name -> extra arguments of a run that must fail as bad input: a missing, corrupt or
    foreign checkpoint, or one with fields missing; a run directory that cannot be made."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "corrupt.h5").write_bytes(np.random.default_rng(5).bytes(5000))
    parts = Particles(2, {"x": np.zeros((4, 2)), "v": np.zeros((4, 2)), "p": np.zeros(4),
                          "gid": np.arange(4, dtype=np.int64)})

    def save(name, raw):
        for k in ("m", "rho", "phase") if name == "no_fields" else ():
            del parts.f[k]
        cio.save_checkpoint(MPI.COMM_SELF, str(d / f"{name}.h5"), parts,
                            {"t": 0.1, "step": 3, "scene": raw["scene"]["name"],
                             "scene_toml": dumps(raw)})

    save("other_scene", tomllib.loads((ROOT / "config/planar_rp_100.toml").read_text()))
    raw = tomllib.loads((ROOT / SCENE).read_text())
    raw["scene"]["dx"] = 0.1                        # the runs here use 0.2
    save("other_dx", raw)
    raw["scene"]["dx"] = 0.2                        # this scene, but no m, rho, phase
    save("no_fields", raw)
    (d / "a_file").write_text("")
    cases = {k: ["--restart", str(d / f"{k}.h5")]
             for k in ("missing", "corrupt", "other_scene", "other_dx", "no_fields")}
    cases["out_is_a_file"] = ["--out", str(d / "a_file")]   # argparse: the last --out wins
    return cases


EXPECT = {"missing": "missing.h5: no such file", "corrupt": "corrupt.h5: not a valid checkpoint",
          "other_scene": "checkpoint of scene 'planar_rp_100', not of 'planar_rp_1000'",
          "other_dx": "checkpoint of another scene: scene.dx is 0.1 there, 0.2 here",
          "no_fields": "no_fields.h5: not a valid checkpoint of this scene: no field(s) m, rho, "
                       "phase",
          "out_is_a_file": "a_file: cannot write the run directory"}


def _run_dir_snapshot(out: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_bad_restart_serial_exit_2_one_line_nothing_touched(tmp_path, reference, capsys):
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    before = _run_dir_snapshot(out)
    for name, extra in _bad_inputs(tmp_path / "bad").items():
        # t_end changed (a restart may change it): scene.toml would differ if it were rewritten
        assert main(run_args(out, *extra, t_end=0.8)) == 2, name
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert len(err) == 1 and not cap.out, (name, cap)
        assert err[0].startswith("cisph_par: error: ") and EXPECT[name] in err[0], err
    assert _run_dir_snapshot(out) == before


BAD_INPUTS = """
import json, sys
from mpi4py import MPI
from cisph_par.cli import main
out, cases, common = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3:]
for name, extra in cases.items():
    rc = main(["run", "config/planar_rp_1000.toml", "--out", out] + common + extra)
    if MPI.COMM_WORLD.rank == 0:
        print("RC", name, rc, flush=True)
"""


@needs_mpirun
def test_bad_restart_under_mpirun_exit_2_one_line_from_rank_0(tmp_path, reference):
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    before = _run_dir_snapshot(out)
    cases = _bad_inputs(tmp_path / "bad")
    p = run(wrapped(BAD_INPUTS, out, json.dumps(cases), "--set", "time.t_end=0.8", *COMMON,
                    mpi=True))
    assert p.returncode == 0, p.stderr               # every case returned: no rank hung
    assert re.findall(r"RC (\w+) (\d+)", p.stdout) == [(k, "2") for k in cases]
    err = p.stderr.strip().splitlines()
    assert "Traceback" not in p.stderr and len(err) == len(cases), p.stderr
    for line, name in zip(err, cases):
        assert line.startswith("cisph_par: error: ") and EXPECT[name] in line, (name, line)
    assert _run_dir_snapshot(out) == before
