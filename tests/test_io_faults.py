"""A write that fails (issue "never lose a run", item 1): on any rank, at a field output or a
checkpoint, the whole job ends within seconds with one line naming the file and the cause,
exit 5, and the run can be resumed to the result of an uninterrupted run.

Faults are planted from outside, as in tests/test_faults.py: a ``python -c`` wrapper makes the
collective HDF5 write (:func:`cisph_par.io.fields._write_slab`) fail on one rank, either after
the collective call returned (what a full disk does: the call completes everywhere, the error is
one rank's) or before it (the rank never joins, the others wait inside the call). A real full
disk is a small tmpfs, where the system allows mounting one.
"""
import os
import re
import shlex
import shutil
import subprocess
import sys
import time

import pytest
from mpi4py import MPI

import cisph_par.io as cio
from cisph_par.errors import InputError
from test_faults import (ENV, MPIRUN, ROOT, SCENE, T_END, assert_same_run, needs_mpirun,  # noqa: F401
                         reference, run, run_args, series, wrapped)

# argv: file ("fields.h5" or "checkpoint"), rank, "after" | "before", the k-th write of that
# file (an output or a checkpoint) at which to fail, then cisph_par's own arguments
INJECT = """
import sys, time
from mpi4py import MPI
import cisph_par.io as cio
import cisph_par.io.fields as fw
import cisph_par.io.checkpoint as ck
WHERE, RANK, AFTER, K = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "after", int(sys.argv[4])
calls = {"file": 0, "slab": 0}
real_slab, real_write, real_save = fw._write_slab, fw.FieldWriter.write, ck.save_checkpoint
def count(real):
    def wrapper(*a, **k):
        calls["file"] += 1
        calls["slab"] = 0
        return real(*a, **k)
    return wrapper
if WHERE == "fields.h5":
    fw.FieldWriter.write = count(real_write)
else:
    cio.save_checkpoint = count(real_save)
def slab(dset, *a):
    hit = WHERE in dset.file.filename and calls["file"] == K and MPI.COMM_WORLD.rank == RANK
    calls["slab"] += hit
    fail = hit and calls["slab"] == 2
    if not fail or AFTER:
        real_slab(dset, *a)
    if fail:
        print(f"INJECTED {time.time()!r}", flush=True)
        raise OSError(28, "No space left on device")
fw._write_slab = slab
from cisph_par.cli import entry
sys.exit(entry(sys.argv[5:]))
"""


def _injected(p: subprocess.CompletedProcess, t_end: float) -> float:
    """Seconds from the planted fault to the end of the job."""
    m = re.search(r"INJECTED (\S+)", p.stdout)
    assert m, (p.stdout, p.stderr)
    return t_end - float(m[1])


def _inject(out, where: str, rank: int, when: str, k: int, mpi: bool = True):
    cmd = wrapped(INJECT, where, rank, when, k, *run_args(out), mpi=mpi)
    p = run(cmd, timeout=120)
    return p, _injected(p, time.time())


def _failed_job(out, where: str, k: int) -> str:
    """Rank 1 of 2 fails its k-th write of ``where`` after the collective call: exit 5 within
    10 s of the fault; the one line on stderr."""
    p, took = _inject(out, where, 1, "after", k)
    assert p.returncode == 5, p.stderr
    assert took < 10
    return _one_line(p.stderr)


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr and "PETSC ERROR" not in stderr
    return lines[0]


@needs_mpirun
def test_field_write_failing_on_one_rank_ends_the_job_and_resumes(tmp_path, reference):
    """HDF5 holds a failed file: nothing more is written, the job ends; the restart from the
    checkpoint before continues the fields file (its torn output dropped) to the same run."""
    out = tmp_path / "run"
    line = _failed_job(out, "fields.h5", 6)     # the output at t = 0.25
    assert re.match(rf"cisph_par: error: rank 1: {re.escape(str(out))}/fields\.h5: cannot write "
                    r"/step_\d+/\w+: No space left on device; the checkpoint at t = 0\.2 is "
                    r"intact$", line), line
    ck = str(out / "checkpoint.h5")
    assert cio.checkpoint_meta(ck)["t"] == pytest.approx(0.2)
    done = run([sys.executable, "-m", "cisph_par", *run_args(out, "--restart", ck)])
    assert done.returncode == 0, done.stderr
    assert "damaged" not in done.stderr             # the fields file continues as it is
    assert_same_run(out, reference, rtol=1e-10, rtol_ke=1e-8, same_ranks=False)


SERIES_FAILS = """
import sys
from mpi4py import MPI
import cisph_par.io.series as sw
real, calls = sw.SeriesWriter.write_row, {"n": 0}
def write_row(self, row):
    calls["n"] += 1
    if calls["n"] == 6 and MPI.COMM_WORLD.rank == 0:
        self._fh.close()                        # the next write fails as a lost disk would
    return real(self, row)
sw.SeriesWriter.write_row = write_row
from cisph_par.cli import entry
sys.exit(entry(sys.argv[1:]))
"""


@needs_mpirun
def test_series_write_failing_checkpoints_and_the_printed_command_resumes(tmp_path, reference):
    """The series is rank 0's alone; its failure is agreed, HDF5 is sound, so the state is
    checkpointed at once and the restart writes the failed output again: nothing is lost."""
    out = tmp_path / "run"
    p = run(wrapped(SERIES_FAILS, *run_args(out), mpi=True))
    assert p.returncode == 5, p.stderr
    line = _one_line(p.stderr)
    assert re.match(rf"cisph_par: error: rank 0: {re.escape(str(out))}/series\.csv: cannot write "
                    r"the row at t = 0\.25: I/O operation on closed file\.; checkpoint written at "
                    r"t = 0\.25; resume with: ", line), line
    assert cio.checkpoint_meta(str(out / "checkpoint.h5"))["t"] == pytest.approx(0.25)
    cmd = shlex.split(line.split("resume with: ", 1)[1])
    assert cmd[:len(MPIRUN) + 1] == MPIRUN + [sys.executable]
    done = run(cmd)                                 # the printed command, as it is
    assert done.returncode == 0, done.stderr
    assert_same_run(out, reference, rtol=1e-10, rtol_ke=1e-8, same_ranks=False)


@needs_mpirun
def test_checkpoint_write_failing_on_one_rank_keeps_the_previous_one(tmp_path, reference):
    out = tmp_path / "run"
    line = _failed_job(out, "checkpoint", 2)    # the checkpoint at t = 0.4
    assert re.match(rf"cisph_par: error: rank 1: {re.escape(str(out))}/checkpoint\.h5\.tmp: "
                    r"cannot write /fields/\w+: No space left on device; the checkpoint at "
                    r"t = 0\.2 is intact$", line), line
    assert not list(out.glob("*.tmp"))
    ck = str(out / "checkpoint.h5")
    assert cio.checkpoint_meta(ck)["t"] == pytest.approx(0.2)
    assert series(out / "series.csv")["t"][-1] == pytest.approx(0.4)
    done = run([sys.executable, "-m", "cisph_par", *run_args(out, "--restart", ck)])
    assert done.returncode == 0, done.stderr
    assert_same_run(out, reference, rtol=1e-10, rtol_ke=1e-8, same_ranks=False)


@needs_mpirun
def test_a_rank_that_fails_outside_the_collective_call_aborts_the_job(tmp_path):
    """Rank 1 fails before it joins the collective write; rank 0 waits inside it for ever.
    Rank 1 gives up after AGREE_TIMEOUT (5 s), prints its line and aborts the job."""
    out = tmp_path / "run"
    p, took = _inject(out, "fields.h5", 1, "before", 6)
    assert p.returncode != 0 and took < 10, (p.returncode, took)
    ours = [ln for ln in p.stderr.splitlines() if ln.startswith("cisph_par:")]
    assert len(ours) == 1 and "Traceback" not in p.stderr, p.stderr
    assert re.match(rf"cisph_par: error \(rank 1\): {re.escape(str(out))}/fields\.h5: cannot "
                    r"write /step_\d+/\w+: No space left on device; the other ranks "
                    r"did not answer within 5 s, aborting the job$", ours[0]), ours[0]
    assert cio.checkpoint_meta(str(out / "checkpoint.h5"))["t"] == pytest.approx(0.2)


def test_serial_failed_write_exit_5_one_line(tmp_path):
    out = tmp_path / "run"
    p, took = _inject(out, "checkpoint", 0, "after", 1, mpi=False)
    assert p.returncode == 5, p.stderr
    line = _one_line(p.stderr)
    assert line.endswith("No space left on device; no checkpoint was written yet"), line
    assert not (out / "checkpoint.h5").exists() and not list(out.glob("*.tmp"))


# ------------------------------------------------------------------------- a real full disk
@pytest.fixture
def small_disk(tmp_path):
    """A 600 KiB tmpfs (root only; skipped where the system does not allow the mount)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs",
                                            str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@needs_mpirun
@pytest.mark.parametrize("check_space", [True, False])
def test_a_full_disk_ends_the_job_with_one_line(small_disk, check_space):
    """With the free-space check (the default) nothing is written that does not fit; without it,
    HDF5 itself meets the full disk, cannot close the file, and the process ends at once after
    its line (HDF5 would crash closing the file at exit)."""
    out = small_disk / "run"
    code = ("import sys\nimport cisph_par.io.guard as g, cisph_par.io.fields as fw, "
            "cisph_par.io.checkpoint as ck\n"
            + ("" if check_space else "fw.check_space = ck.check_space = lambda *a: None\n")
            + "from cisph_par.cli import entry\nsys.exit(entry(sys.argv[1:]))\n")
    t0 = time.time()
    p = run(wrapped(code, *run_args(out, t_end=5.0), mpi=True), timeout=120)
    assert p.returncode == 5, p.stderr
    assert time.time() - t0 < 60
    # OpenMPI's own I/O layer prints a line per failed write; ours is the one line
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and "mca_fbtl" not in ln]
    assert len(lines) == 1 and "PETSC ERROR" not in p.stderr, p.stderr
    assert re.match(r"cisph_par: error: (rank \d: )?\S+: cannot .*(free on its disk|file write "
                    r"failed|No space left on device)", lines[0]), lines[0]
    if (out / "checkpoint.h5").exists():
        assert cio.checkpoint_meta(str(out / "checkpoint.h5"))["t"] > 0


# --------------------------------------------------------------- corrupted checkpoints (item 4)
CHECK_ALL = """
import sys, time, json
from mpi4py import MPI
import cisph_par.io as cio
from cisph_par.errors import InputError
for path in sys.argv[1:]:
    t0 = time.monotonic()
    try:
        cio.checkpoint_meta(path)
        cio.load_checkpoint(MPI.COMM_SELF, path)
        verdict = "ACCEPTED"
    except InputError as exc:
        verdict = "refused: " + str(exc)
    print(json.dumps([path, verdict, time.monotonic() - t0]), flush=True)
"""


def _corrupt(good: bytes, rng, k: int) -> bytes:
    """16 random bytes at a random place: in the first 4 KB for even k (where HDF5 keeps the
    superblock and the root group), anywhere for odd k; every tenth is cut short instead."""
    if k % 10 == 9:
        return good[: int(rng.integers(1, len(good)))]
    hi = 4096 if k % 2 == 0 else len(good) - 16
    at = int(rng.integers(0, hi))
    bad = bytearray(good)
    bad[at:at + 16] = rng.bytes(16)
    return bytes(bad) if bytes(bad) != good else _corrupt(good, rng, k)


def test_fifty_corrupted_checkpoints_are_refused_before_hdf5_reads_them(tmp_path, reference):
    import numpy as np
    good = (reference / "checkpoint.h5").read_bytes()
    rng = np.random.default_rng(19)
    paths = []
    for k in range(50):
        path = tmp_path / f"bad{k:02d}.h5"
        path.write_bytes(_corrupt(good, rng, k))
        paths.append(str(path))
    p = run([sys.executable, "-c", CHECK_ALL, *paths], timeout=300)
    import json
    got = [json.loads(ln) for ln in p.stdout.splitlines()]
    assert p.returncode == 0 and len(got) == 50, (p.returncode, p.stderr[-2000:], got[-1:])
    for path, verdict, took in got:
        assert verdict.startswith(f"refused: {path}: not a valid checkpoint: "), verdict
        assert took < 10
    # and through the command line: exit 2, one line, nothing else
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    for path in paths[:2]:
        shutil.copy(path, out / "checkpoint.h5")
        t0 = time.monotonic()
        q = run([sys.executable, "-m", "cisph_par",
                 *run_args(out, "--restart", str(out / "checkpoint.h5"), t_end=0.8)])
        assert q.returncode == 2 and time.monotonic() - t0 < 10, q.stderr
        assert _one_line(q.stderr).startswith("cisph_par: error: ")


def test_edited_checkpoint_metadata_is_refused(tmp_path, reference):
    """Changing the time in the metadata text (same length, so HDF5 would read it happily) is
    caught by the digest; it used to continue from a relabelled state."""
    good = (reference / "checkpoint.h5").read_bytes()
    at = good.find(b'"t": 0.6')
    assert at > 0
    path = tmp_path / "edited.h5"
    path.write_bytes(good[:at] + b'"t": 0.3' + good[at + 8:])
    with pytest.raises(InputError, match="do not match its digest"):
        cio.checkpoint_meta(str(path))


# ------------------------------------------------------- a damaged fields file at a restart (item 9)
def test_restart_with_damaged_fields_metadata_never_crashes(tmp_path, reference):
    """16 random bytes in the fields file's first 4 KB (its superblock, root group and heap):
    HDF5 segfaulted reading some of them in the restart. Now a serial child process opens the
    file first; the run continues it, or sets it aside and starts a new one, exit 0 always."""
    import numpy as np

    from cisph_par.cli import main
    rng = np.random.default_rng(23)
    good = (reference / "fields.h5").read_bytes()
    aside = 0
    for k in range(8):
        out = tmp_path / f"run{k}"
        shutil.copytree(reference, out)
        bad = bytearray(good)
        at = int(rng.integers(0, 4096))
        bad[at:at + 16] = rng.bytes(16)
        (out / "fields.h5").write_bytes(bytes(bad))
        ck = str(out / "checkpoint.h5")
        assert main(run_args(out, "--restart", ck, t_end=0.7)) == 0, k
        aside += (out / "fields.h5.damaged").exists()
        assert (out / "fields.xdmf").read_text().count("<Time ") >= 2
    assert aside >= 1           # the draw includes damage HDF5 cannot read past


def test_validate_into_a_directory_it_cannot_write_is_one_line(tmp_path, reference, capsys):
    """The table is printed; the files cannot be written (here validation.json is a directory,
    as good as a read-only disk, even for root): exit 5, one line, no traceback."""
    from cisph_par.cli import main
    out = tmp_path / "run"
    shutil.copytree(reference, out)
    (out / "validation.json").mkdir()
    (out / "validation.json" / "keep").write_text("")
    assert main(["validate", str(out)]) == 5
    cap = capsys.readouterr()
    assert "e_2" in cap.out
    assert cap.err.strip() == (f"cisph_par: error: {out}: cannot write the validation files: "
                               "Is a directory"), cap.err
