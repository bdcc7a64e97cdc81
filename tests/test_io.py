"""cisph_par.io on one rank: file layout details, restarts, failure modes (tests/mpi for N ranks)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

import cisph_par.io as cio
from cisph_par.errors import InputError, OutputFailure
from cisph_par.io.checkpoint import _checksum
from cisph_par.particles import Particles

COMM = MPI.COMM_WORLD
SRC = Path(__file__).resolve().parent.parent / "src"


def particles(n: int = 50, dim: int = 2, shift: float = 0.0) -> Particles:
    gid = np.arange(n, dtype=np.int64)[::-1] * 2 + 5
    rng = np.random.default_rng(n)
    return Particles(dim, {"x": rng.random((n, dim)) + shift, "v": rng.random((n, dim)),
                           "p": rng.random(n), "gid": gid, "phase": (gid % 3).astype(np.int8),
                           "flag": gid % 2 == 0, "w32": rng.random(n).astype(np.float32)})


def test_import_does_not_pull_petsc():
    code = "import sys, cisph_par.io; print('petsc4py' in sys.modules, 'h5py' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(SRC)}).stdout.split()
    assert out == ["False", "True"]


def test_h5py_is_the_mpi_build():
    import h5py

    assert h5py.get_config().mpi


def test_fields_layout_2d(tmp_path):
    import h5py

    parts = particles()
    parts.append({"gid": np.array([999]), "x": np.ones((1, 2))}, as_owned=False)  # a ghost
    w = cio.FieldWriter(COMM, str(tmp_path), 2, ["p", "v", "phase", "gid", "flag", "w32"])
    w.write(1.5, 123, parts)
    assert not list(tmp_path.glob("*.tmp"))
    with h5py.File(tmp_path / "fields.h5", "r") as f:
        g = f["step_000123"]
        assert (g.attrs["t"], g.attrs["step"], g.attrs["n"]) == (1.5, 123, 50)
        assert json.loads(g.attrs["fields"])[0] == "x"  # x always, as the geometry
        assert g["x"].shape == (50, 3) and np.all(g["x"][:, 2] == 0)
        assert np.array_equal(g["v"][:, :2], parts.v[:50])
        assert g["phase"].dtype == np.int8 and g["gid"].dtype == np.int64
        assert g["w32"].dtype == np.float32 and g["flag"].dtype == np.uint8
        assert 999 not in g["gid"][()]
        assert np.array_equal(f["polyvertex_50"][:, 0], np.arange(50))
    text = (tmp_path / "fields.xdmf").read_text()
    assert 'CollectionType="Temporal"' in text and 'TopologyType="Polyvertex"' in text
    assert 'NumberOfElements="50"' in text and "fields.h5:/step_000123/v" in text


def test_fields_3d_not_padded_and_empty_output(tmp_path):
    import meshio

    w = cio.FieldWriter(COMM, str(tmp_path), 3, ["v", "gid"])
    w.write(0.0, 0, particles(0, 3))  # no particles at all: stored, left out of the index
    w.write(0.1, 1, particles(20, 3))
    with meshio.xdmf.TimeSeriesReader(tmp_path / "fields.xdmf") as reader:
        assert reader.num_steps == 1
        points, _ = reader.read_points_cells()
        t, data, _ = reader.read_data(0)
    assert t == 0.1 and points.shape == (20, 3) and data["v"].shape == (20, 3)
    assert w.times == [0.0, 0.1]


def test_fields_rewrite_same_time_and_append_without_t_restart(tmp_path):
    import h5py

    w = cio.FieldWriter(COMM, str(tmp_path), 2, ["p"])
    for k in range(4):
        w.write(0.5 * k, 10 * k, particles(shift=k))
    w2 = cio.FieldWriter(COMM, str(tmp_path), 2, ["p"], append=True)
    assert w2.times == [0.0, 0.5, 1.0, 1.5]
    w2.write(1.0, 20, particles(shift=9))  # the restart's first output drops 1.0 and 1.5
    assert w2.times == [0.0, 0.5, 1.0]
    with h5py.File(tmp_path / "fields.h5", "r") as f:
        assert sorted(k for k in f if k.startswith("step")) == [
            "step_000000", "step_000010", "step_000020"]
        assert f["step_000020/x"][0, 0] >= 9
    assert (tmp_path / "fields.xdmf").read_text().count("<Time ") == 3


def test_the_index_from_cached_grids_is_the_document_built_afresh(tmp_path):
    """The writer keeps each output's grid text; the index it writes after many outputs,
    one rewritten at the same time with other fields, is the whole document built anew,
    and parses as XML."""
    import xml.etree.ElementTree as ET

    from cisph_par.io.fields import xdmf_text

    w = cio.FieldWriter(COMM, str(tmp_path), 2, ["p", "v"])
    for k in range(6):
        w.write(0.25 * k, k, particles(30 + k))
    w.names = ["x", "p"]                    # the restart's output: same group, fewer fields
    w.write(1.0, 4, particles(34))
    text = (tmp_path / "fields.xdmf").read_text()
    assert text == xdmf_text(w._outputs)
    assert text.count("<Time ") == 5 and text.count("step_000004/v") == 0
    times = [float(e.get("Value")) for e in ET.fromstring(text).iter("Time")]
    assert times == [0.0, 0.25, 0.5, 0.75, 1.0]


def test_fields_append_to_damaged_file_keeps_it_aside_and_starts_anew(tmp_path, capsys):
    """A crash during an output must not block the restart: the damaged file is kept."""
    junk = b"not hdf5" * 100
    for k, aside in enumerate(["fields.h5.damaged", "fields.h5.damaged.1"]):
        (tmp_path / "fields.h5").write_bytes(junk + bytes([k]))
        w = cio.FieldWriter(COMM, str(tmp_path), 2, ["p"], append=True, t_restart=1.0)
        assert w.times == []
        w.write(1.0, 5, particles())
        assert w.times == [1.0] and (tmp_path / aside).read_bytes() == junk + bytes([k])
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "warning" in err[0] and aside in err[0], err


def test_fields_append_drops_outputs_a_crash_left_incomplete(tmp_path):
    import h5py

    w = cio.FieldWriter(COMM, str(tmp_path), 2, ["p"])
    w.write(0.0, 0, particles())
    w.write(0.5, 10, particles())
    with h5py.File(tmp_path / "fields.h5", "a") as f:  # what a SIGKILL mid-output can leave
        torn = f.create_group("step_000020")
        torn.attrs.update({"t": 1.0, "step": 20, "n": 50, "fields": json.dumps(["x", "p"])})
        torn["x"] = np.zeros((50, 3))                   # p never written
        f.create_group("step_000030")                   # not even its attributes
        short = f.create_group("step_000040")
        short.attrs.update({"t": 2.0, "step": 40, "n": 50, "fields": json.dumps(["x"])})
        short["x"] = np.zeros((7, 3))                   # wrong row count
    for t_restart in (None, 0.6):
        w2 = cio.FieldWriter(COMM, str(tmp_path), 2, ["p"], append=True, t_restart=t_restart)
        assert w2.times == [0.0, 0.5]
        with h5py.File(tmp_path / "fields.h5", "r") as f:
            assert sorted(k for k in f if k.startswith("step")) == ["step_000000", "step_000010"]
    w2.write(1.0, 20, particles())
    assert (tmp_path / "fields.xdmf").read_text().count("<Time ") == 3


def test_checksum_independent_of_split():
    a = np.random.default_rng(3).random((101, 3))
    for arr in (a, (a[:, 0] * 100).astype(np.int8), a[:, :2].astype(np.float32)):
        whole = _checksum(arr, 0)
        with np.errstate(over="ignore"):  # the sum is meant to wrap mod 2**64
            assert whole == _checksum(arr[:40], 0) + _checksum(arr[40:], 40)
        bumped = arr.copy()
        bumped[77] = bumped[78]
        assert _checksum(bumped, 0) != whole


def test_checkpoint_round_trip_serial(tmp_path):
    path = str(tmp_path / "ck.h5")
    parts = particles()
    parts.add_field("u_star", vector=True)[:] = 7.0
    meta = {"t": 0.1 + 0.2, "step": 3, "scene": "s", "scene_hash": "h", "dt": 1e-3}
    cio.save_checkpoint(COMM, path, parts, meta)
    fields, got = cio.load_checkpoint(COMM, path)
    assert got == meta and cio.checkpoint_meta(path) == meta
    assert set(fields) == set(parts.f)
    for k, v in parts.f.items():
        assert fields[k].dtype == v.dtype and np.array_equal(fields[k], v), k
    again = Particles(2, fields)
    assert again.kinds["u_star"][1] and again.kinds == parts.kinds


def test_checkpoint_failure_keeps_previous(tmp_path, monkeypatch):
    from cisph_par.io import checkpoint

    path = str(tmp_path / "ck.h5")
    cio.save_checkpoint(COMM, path, particles(), {"t": 1.0})
    with pytest.raises(TypeError):  # meta that is not JSON: nothing written
        cio.save_checkpoint(COMM, path, particles(), {"t": object()})

    def crash(*args):
        raise RuntimeError("disk full")

    monkeypatch.setattr(checkpoint, "write_rows", crash)  # fails with the .tmp half written
    with pytest.raises(OutputFailure, match=r"ck\.h5\.tmp: cannot write the checkpoint: disk full"):
        cio.save_checkpoint(COMM, path, particles(), {"t": 2.0})
    monkeypatch.undo()
    assert not os.path.exists(path + ".tmp")    # removed: it may be what filled the disk
    assert cio.checkpoint_meta(path) == {"t": 1.0}
    assert cio.load_checkpoint(COMM, path)[1] == {"t": 1.0}
    with pytest.raises(InputError, match="does not exist"):
        cio.save_checkpoint(COMM, str(tmp_path / "no" / "ck.h5"), particles(), {})


def test_checkpoint_wrong_format(tmp_path):
    import h5py

    path = str(tmp_path / "other.h5")
    with h5py.File(path, "w") as f:
        f["fields/gid"] = np.arange(3)
    with pytest.raises(InputError, match="not a cisph_par checkpoint"):
        cio.load_checkpoint(COMM, path)
    with pytest.raises(InputError, match="no such file"):
        cio.checkpoint_meta(str(tmp_path / "nope.h5"))


def test_series_precision_and_columns(tmp_path):
    path = tmp_path / "series.csv"
    with cio.SeriesWriter(COMM, str(path), ["t", "R", "P_B", "k"]) as ser:
        ser.write_row({"t": 0.1, "R": np.float64(1) / 3, "P_B": 1e-300, "k": np.int64(4)})
        ser.write_row({"t": 0.2, "R": float("nan")})  # missing columns stay empty
        with pytest.raises(KeyError):
            ser.write_row({"t": 0.3, "bogus": 1})
    lines = path.read_text().splitlines()
    assert lines == ["t,R,P_B,k", f"0.1,{1 / 3!r},1e-300,4", "0.2,nan,,"]
    with pytest.raises(ValueError):
        cio.SeriesWriter(COMM, str(path), ["R", "t"])


def test_series_append_drops_stale_and_torn_rows(tmp_path):
    path = tmp_path / "series.csv"
    path.write_text("t,R\n0.0,1.0\n0.5,1.1\n1.0,1.2\n1.5,1.3\n2.0,1.")  # torn last line
    with cio.SeriesWriter(COMM, str(path), ["t", "R"], append=True, t_restart=1.0) as ser:
        ser.write_row({"t": 1.0, "R": 2.0})
    assert path.read_text() == "t,R\n0.0,1.0\n0.5,1.1\n1.0,2.0\n"
    path.write_text("t,R\n0.0,1.0\n0.5,")
    with cio.SeriesWriter(COMM, str(path), ["t", "R", "E"], append=True) as ser:
        ser.write_row({"t": 0.5, "R": 3.0, "E": 1.0})
    assert path.read_text() == "t,R,E\n0.0,1.0,\n0.5,3.0,1.0\n"
