"""cisph_par.io under MPI: fields.h5/xdmf, checkpoint round trips, corrupt files, series.

Run with ``mpirun -n N python -m pytest -q tests/mpi/test_io.py`` for any N >= 1. Every
assertion is made on a value all ranks agree on (broadcast or allgathered first), so a
failure fails on every rank together and never leaves another rank waiting in a collective.
"""
import os
import re
import shutil
import tempfile
import traceback

import numpy as np
import pytest
from mpi4py import MPI

import cisph_par.io as cio
from cisph_par.errors import InputError
from cisph_par.particles import Particles

COMM = MPI.COMM_WORLD
N_TOTAL = 317
DIM = 2
NAMES = ["x", "v", "p", "rho", "phase", "gid"]
GIDS = 1000 + 3 * np.random.default_rng(7).permutation(N_TOTAL)  # known, not contiguous


def on_root(fn) -> None:
    """Run the check ``fn`` on rank 0 only; every rank asserts its outcome."""
    msg = None
    if COMM.rank == 0:
        try:
            fn()
        except Exception:  # any failure, including AssertionError, is reported to every rank
            msg = traceback.format_exc()
    msg = COMM.bcast(msg)
    assert msg is None, msg


def all_agree(ok: bool, what: str) -> None:
    """Assert ``ok`` on every rank, failing everywhere if it fails anywhere."""
    oks = COMM.allgather(bool(ok))
    assert all(oks), f"{what}: failed on ranks {[r for r, o in enumerate(oks) if not o]}"


def expected(gid: np.ndarray, k: int) -> dict:
    """Field values of particles ``gid`` at output ``k`` (a pure function of gid and k)."""
    g = gid.astype(np.float64)
    return {"x": np.c_[0.01 * g + k, np.sin(g)], "v": np.c_[np.cos(g), g * 1e-3 - k],
            "p": g / 7.0 + k, "rho": 1000.0 + np.sqrt(g), "phase": (gid % 3).astype(np.int8),
            "gid": gid.astype(np.int64), "m": np.full(len(g), 0.25),
            "tag": (g * 0.5).astype(np.float32), "q": np.c_[g, -g, 2 * g]}


def make_particles(k: int = 0, ghosts: int = 5) -> Particles:
    """This rank's particles at output ``k``: an uneven split that shifts with ``k``, the last
    rank owning none (when there are several), plus a few ghost rows that must not be written."""
    size, rank = COMM.size, COMM.rank
    weights = np.array([(r + k) % 3 + 1 for r in range(size)], float)
    if size > 1:
        weights[-1] = 0.0
    counts = np.floor(weights / weights.sum() * N_TOTAL).astype(int)
    counts[0] += N_TOTAL - counts.sum()
    cuts = np.r_[0, np.cumsum(counts)]
    mine = GIDS[cuts[rank]:cuts[rank + 1]]
    ghost_gid = GIDS[:ghosts] + 10**6  # values that would show if ghosts leaked into a file
    parts = Particles(DIM, expected(np.r_[mine, ghost_gid], k), n_owned=len(mine))
    return parts


@pytest.fixture(scope="module")
def shared_dir():
    """One directory all ranks see (pytest's tmp_path differs per rank)."""
    path = COMM.bcast(tempfile.mkdtemp(prefix="cisph_io_") if COMM.rank == 0 else None)
    yield path
    COMM.Barrier()
    if COMM.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def by_gid(fields: dict) -> dict:
    order = np.argsort(fields["gid"])
    return {k: np.asarray(v)[order] for k, v in fields.items()}


def test_split_is_uneven_with_an_empty_rank():
    counts = COMM.allgather(make_particles().n_owned)
    assert sum(counts) == N_TOTAL
    if COMM.size > 1:
        assert counts[-1] == 0 and len(set(counts)) > 1


# ---------------------------------------------------------------------------------------------
# fields.h5 + fields.xdmf

TIMES = [0.0, 0.25, 0.5]


def _write_three(out: str) -> None:
    writer = cio.FieldWriter(COMM, out, DIM, NAMES)
    for k, t in enumerate(TIMES):
        writer.write(t, 40 * k, make_particles(k))


def _padded(a: np.ndarray) -> np.ndarray:
    return np.c_[a, np.zeros(len(a))] if a.ndim == 2 else a


def _check_h5(out: str) -> None:
    import h5py

    with h5py.File(os.path.join(out, "fields.h5"), "r") as f:
        groups = sorted((g for g in f if g.startswith("step_")), key=lambda g: f[g].attrs["t"])
        assert [f[g].attrs["t"] for g in groups] == TIMES
        for k, g in enumerate(groups):
            assert f[g].attrs["n"] == N_TOTAL and f[g].attrs["step"] == 40 * k
            got = by_gid({name: f[g][name][()] for name in NAMES})
            assert np.array_equal(got["gid"], np.sort(GIDS))
            want = expected(got["gid"], k)
            for name in NAMES:
                assert got[name].dtype == want[name].dtype, name
                assert np.array_equal(got[name], _padded(want[name])), (g, name)


def _check_xdmf(out: str) -> None:
    import meshio

    with meshio.xdmf.TimeSeriesReader(os.path.join(out, "fields.xdmf")) as reader:
        assert reader.num_steps == len(TIMES)
        for k in range(reader.num_steps):
            # the reader takes points from one grid; point it at step k's (particles move)
            reader.mesh_grid = reader.collection[k]
            points, cells = reader.read_points_cells()
            t, point_data, _ = reader.read_data(k)
            assert t == TIMES[k] and cells[0].type == "vertex"
            assert len(cells[0].data) == N_TOTAL
            order = np.argsort(point_data["gid"])
            want = expected(point_data["gid"][order], k)
            assert np.array_equal(points[order], _padded(want["x"]))
            for name in NAMES[1:]:
                assert np.array_equal(point_data[name][order], _padded(want[name])), name
                assert point_data[name].dtype == want[name].dtype, name


def test_fields_h5_and_xdmf(shared_dir):
    out = os.path.join(shared_dir, "run")
    _write_three(out)
    COMM.Barrier()
    on_root(lambda: _check_h5(out))
    on_root(lambda: _check_xdmf(out))


def test_fields_append_drops_later_outputs(shared_dir):
    out = os.path.join(shared_dir, "restart")
    _write_three(out)
    writer = cio.FieldWriter(COMM, out, DIM, NAMES, append=True, t_restart=0.25)
    all_agree(writer.times == [0.0], "outputs kept at the restart")
    writer.write(0.25, 40, make_particles(1))
    writer.write(0.5, 80, make_particles(2))
    COMM.Barrier()
    on_root(lambda: _check_h5(out))
    on_root(lambda: _check_xdmf(out))


# ---------------------------------------------------------------------------------------------
# checkpoints

META = {"t": 0.123456789012345678, "step": 77, "scene": "planar", "scene_hash": "ab12",
        "dt": 1.0 / 3.0, "extra": [1, 2]}


def _full(fields: dict, comm) -> dict:
    """All rows of a distributed field dict (small test data), sorted by gid."""
    parts = comm.allgather(fields)
    return by_gid({k: np.concatenate([p[k] for p in parts]) for k in fields})


def _same_as_written(full: dict) -> bool:
    want = by_gid(expected(GIDS, 3))
    return (set(full) == set(want) and all(
        full[k].dtype == want[k].dtype and np.array_equal(full[k], want[k]) for k in want))


def test_checkpoint_round_trip(shared_dir):
    path = os.path.join(shared_dir, "ck.h5")
    cio.save_checkpoint(COMM, path, make_particles(3), META)
    fields, meta = cio.load_checkpoint(COMM, path)
    n_local = len(fields["gid"])
    counts = COMM.allgather(n_local)
    all_agree(max(counts) - min(counts) <= 1, f"even split of rows: {counts}")
    all_agree(meta == META and cio.checkpoint_meta(path) == META, "meta round trip")
    all_agree(_same_as_written(_full(fields, COMM)), "fields on the same comm")
    alone, meta_self = cio.load_checkpoint(MPI.COMM_SELF, path)
    all_agree(_same_as_written(by_gid(alone)) and meta_self == META, "fields on COMM_SELF")
    all_agree(not os.path.exists(path + ".tmp"), "no temporary left")


def _make_bad(path: str, how: str) -> None:
    """Rank 0 writes a damaged checkpoint of kind ``how``."""
    import h5py

    if how == "random":
        with open(path, "wb") as fh:
            fh.write(np.random.default_rng(1).bytes(4096))
    elif how == "no_fields":
        with h5py.File(path, "w") as f:
            f.attrs.update({"format": "cisph_par.checkpoint", "version": 1, "n": 3,
                            "dim": 2, "meta": "{}"})
            f.create_dataset("fields/x", data=np.zeros((3, 2)))
    elif how == "truncated":
        shutil.copy(path.replace(how, "good"), path)
        with open(path, "r+b") as fh:
            fh.truncate(os.path.getsize(path) // 2)
    elif how == "flipped":  # one bit of p's raw data: only the checksum can notice
        shutil.copy(path.replace(how, "good"), path)
        with h5py.File(path, "r") as f:
            at = f["fields/p"].id.get_offset() + 8 * 5 + 3
        with open(path, "r+b") as fh:
            fh.seek(at)
            byte = fh.read(1)[0]
            fh.seek(at)
            fh.write(bytes([byte ^ 0x10]))


@pytest.mark.parametrize("how", ["missing", "random", "no_fields", "truncated", "flipped"])
def test_bad_checkpoint_raises_input_error_everywhere(shared_dir, how):
    good = os.path.join(shared_dir, "good.h5")
    cio.save_checkpoint(COMM, good, make_particles(3), META)
    path = os.path.join(shared_dir, f"{how}.h5")
    if how != "missing":
        on_root(lambda: _make_bad(path, how))
    COMM.Barrier()
    try:
        cio.load_checkpoint(COMM, path)
        msg = None
    except InputError as exc:
        msg = str(exc)
    msgs = COMM.allgather(msg)
    all_agree(msg is not None and path in msg and "\n" not in msg, f"{how}: {msgs}")
    if how == "flipped":  # one bit of data: the whole-file digest shows it before HDF5 reads
        all_agree("digest" in msg, msg)
    with pytest.raises(InputError, match=re.escape(path)):
        cio.checkpoint_meta(path)


def test_checkpoint_rejects_mismatched_fields(shared_dir):
    parts = make_particles(3)
    if COMM.rank == 0:
        parts.add_field("only_here")
    raised = False
    try:
        cio.save_checkpoint(COMM, os.path.join(shared_dir, "mismatch.h5"), parts, META)
    except ValueError:
        raised = True
    all_agree(raised or COMM.size == 1, "fields differing between ranks")


# ---------------------------------------------------------------------------------------------
# series.csv


def test_series_append_drops_rows_from_restart(shared_dir):
    path = os.path.join(shared_dir, "series.csv")
    cols = ["t", "R", "P_B", "n"]
    ts = [0.1 * i for i in range(6)]
    with cio.SeriesWriter(COMM, path, cols) as ser:
        for i, t in enumerate(ts):
            ser.write_row({"t": t, "R": 1.0 / 3.0 + t, "P_B": np.float64(2.0) ** 0.5, "n": i})
    with cio.SeriesWriter(COMM, path, cols, append=True, t_restart=ts[3]) as ser:
        for i, t in enumerate(ts[3:], 3):
            ser.write_row({"t": t, "R": 1.0 / 3.0 + t, "P_B": 2.0 ** 0.5, "n": i})

    def check():
        rows = np.loadtxt(path, delimiter=",", skiprows=1)
        assert open(path).readline().strip() == "t,R,P_B,n"
        assert rows[:, 0].tolist() == ts  # no duplicate, no gap, exact
        assert rows[:, 1].tolist() == [1.0 / 3.0 + t for t in ts]
        assert rows[:, 2].tolist() == [2.0 ** 0.5] * len(ts)

    on_root(check)
