"""Particle fields over time: parallel HDF5 (``fields.h5``) indexed by XDMF (``fields.xdmf``).

Each output time is one group ``/step_NNNNNN`` (attrs ``t``, ``step``, ``n``, ``fields``) holding
one dataset per field over the global particle count; every rank writes its owned rows as one
contiguous slab (offset = sum of the owned counts of the lower ranks), collectively through
h5py's ``mpio`` driver. Vectors are stored with 3 components (zero-padded in 2D) so ParaView
shows them as vectors and ``x`` can serve as the XYZ geometry. Rank 0 rewrites the XDMF index
(a temporal collection of Polyvertex grids) atomically after each output, so ParaView opens
the run as an animation at any moment, even while it is still running.

The low-level helpers here (:func:`open_mpio`, :func:`write_rows`) are shared with the
checkpoint module.
"""
from __future__ import annotations

import json
import os
import sys
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Sequence

import numpy as np

# Debian's h5py picks its MPI build only under mpirun or with this variable set before import.
os.environ.setdefault("H5PY_ALWAYS_USE_MPI", "1")
import h5py  # noqa: E402
from h5py import h5fd, h5p, h5s  # noqa: E402

from ..errors import InputError  # noqa: E402
from ..h5scan import Output as _Output, probe, scan as _scan  # noqa: E402
from .guard import agree, agreed, check_space, collective_file, first_line  # noqa: E402,F401 (re-exported)

if TYPE_CHECKING:
    from ..particles import Particles

H5_NAME = "fields.h5"
XDMF_NAME = "fields.xdmf"


# ---------------------------------------------------------------------------------------------
# shared parallel-HDF5 helpers


def require_mpi_h5py() -> None:
    """Fail clearly when the serial h5py build was loaded (h5py imported before cisph_par.io)."""
    if not h5py.get_config().mpi:
        raise RuntimeError(
            "h5py was loaded without MPI support: import cisph_par.io before h5py "
            "or set H5PY_ALWAYS_USE_MPI=1")


def open_mpio(path: str, mode: str, comm, **kw) -> h5py.File:
    """Open ``path`` collectively on ``comm`` with the mpio driver (``kw``: h5py.File's)."""
    require_mpi_h5py()
    return h5py.File(path, mode, driver="mpio", comm=comm, **kw)


def write_rows(comm, dset: h5py.Dataset, arr: np.ndarray, offset: int) -> None:
    """Collectively write this rank's rows ``arr`` at global row ``offset`` of ``dset``.

    Every rank of the file's communicator ``comm`` must call this, also with zero rows: h5py's
    own ``dset[a:b] = ...`` returns early on an empty selection, which would leave the other
    ranks waiting in the collective write for ever, so the dataspaces are built here by hand.
    A write that fails on any rank raises OutputFailure on every rank (:func:`guard.agree`).
    """
    if dset.shape[0] == 0:  # no storage allocated; every rank knows, so all skip together
        return
    arr = np.ascontiguousarray(arr, dtype=dset.dtype)
    fspace = dset.id.get_space()
    if arr.shape[0]:
        fspace.select_hyperslab((offset,) + (0,) * (arr.ndim - 1), arr.shape)
        mspace = h5s.create_simple(arr.shape)
    else:
        fspace.select_none()
        arr = np.zeros((1,) + arr.shape[1:], dset.dtype)
        mspace = h5s.create_simple(arr.shape)
        mspace.select_none()
    dxpl = h5p.create(h5p.DATASET_XFER)
    dxpl.set_dxpl_mpio(h5fd.MPIO_COLLECTIVE)
    err = None
    try:
        _write_slab(dset, mspace, fspace, arr, dxpl)
    except Exception as exc:  # the collective call returned on every rank: agree on it now
        err = f"{dset.file.filename}: cannot write {dset.name}: {first_line(exc)}"
    agree(comm, err)


def _write_slab(dset: h5py.Dataset, mspace, fspace, arr: np.ndarray, dxpl) -> None:
    """The collective HDF5 write itself (a function of its own so the fault-injection tests
    can make it fail on one rank)."""
    dset.id.write(mspace, fspace, arr, dxpl=dxpl)


def layout(comm, n_local: int, signature) -> tuple[int, int, int]:
    """(offset, global count, this rank's count); checks ``signature`` agrees on all ranks.

    Datasets are created collectively, so their names, dtypes and shapes must be identical on
    every rank; a mismatch raises the same ValueError on all ranks instead of corrupting the file.
    """
    gathered = comm.allgather((int(n_local), signature))
    counts = [c for c, _ in gathered]
    if any(s != gathered[0][1] for _, s in gathered):
        raise ValueError(f"field names/dtypes/shapes differ between ranks: {gathered[0][1]} "
                         f"vs {next(s for _, s in gathered if s != gathered[0][1])}")
    return sum(counts[:comm.rank]), sum(counts), counts[comm.rank]


# ---------------------------------------------------------------------------------------------
# XDMF index


def _xdmf_type(dtype: np.dtype) -> tuple[str, str]:
    """XDMF (DataType, Precision) of a numpy dtype (meshio reads Int/UInt/Float)."""
    dtype = np.dtype(dtype)
    kind = {"f": "Float", "i": "Int", "u": "UInt", "b": "UInt"}[dtype.kind]
    return kind, str(dtype.itemsize)


def _data_item(parent: ET.Element, ref: str, dtype: str, shape: tuple) -> None:
    kind, prec = _xdmf_type(np.dtype(dtype))
    item = ET.SubElement(parent, "DataItem", DataType=kind, Precision=prec, Format="HDF",
                         Dimensions=" ".join(str(s) for s in shape))
    item.text = ref


def _attribute_type(trailing: tuple) -> str:
    ncols = int(np.prod(trailing)) if trailing else 1
    return {1: "Scalar", 3: "Vector", 6: "Tensor6", 9: "Tensor"}.get(ncols, "Matrix")


def _grid(out: _Output, h5_name: str) -> ET.Element:
    """The Uniform Polyvertex grid of one output time."""
    grid = ET.Element("Grid", Name=out.group, GridType="Uniform")
    ET.SubElement(grid, "Time", Value=repr(out.t))
    topo = ET.SubElement(grid, "Topology", TopologyType="Polyvertex",
                         NumberOfElements=str(out.n), NodesPerElement="1")
    _data_item(topo, f"{h5_name}:/polyvertex_{out.n}", "<i8", (out.n, 1))
    for name, dtype, trailing in out.fields:
        ref = f"{h5_name}:/{out.group}/{name}"
        if name == "x":
            _data_item(ET.SubElement(grid, "Geometry", GeometryType="XYZ"), ref, dtype,
                       (out.n, 3))
            continue
        att = ET.SubElement(grid, "Attribute", Name=name, Center="Node",
                            AttributeType=_attribute_type(trailing))
        _data_item(att, ref, dtype, (out.n,) + tuple(trailing))
    return grid


# The grid's depth in the document (Xdmf > Domain > Grid collection > Grid): its indentation.
_GRID_LEVEL = 3


def grid_text(out: _Output, h5_name: str = H5_NAME) -> str:
    """One output's grid as it stands in :func:`xdmf_text`'s document, its own lines indented
    to its depth there (a leading newline and indent included, no trailing one)."""
    grid = _grid(out, h5_name)
    ET.indent(grid, level=_GRID_LEVEL)
    return "\n" + "  " * _GRID_LEVEL + ET.tostring(grid, encoding="unicode").rstrip()


def xdmf_text(outputs: Sequence[_Output], h5_name: str = H5_NAME,
              grids: dict | None = None) -> str:
    """The XDMF 3 document of a temporal collection of Polyvertex grids, one per output.

    ``grids``: a cache of :func:`grid_text` by output group, kept by the caller. Why: the
    writer rewrites the whole index after every output, and serializing every grid again each
    time grew as the square of the outputs (3 s of a 14 s run at 141 outputs).
    """
    shown = [o for o in sorted(outputs, key=lambda o: o.t)
             if o.n > 0]  # a grid of zero points breaks readers; the HDF5 group still exists
    cache = {} if grids is None else grids
    body = []
    for out in shown:
        key = (out.group, out.t, out.n, repr(out.fields), h5_name)
        if key not in cache:
            cache[key] = grid_text(out, h5_name)
        body.append(cache[key])
    head = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n  <Domain>\n'
            '    <Grid Name="particles" GridType="Collection" CollectionType="Temporal"')
    if not body:
        return head + " />\n  </Domain>\n</Xdmf>\n"
    return head + ">" + "".join(body) + "\n    </Grid>\n  </Domain>\n</Xdmf>\n"


def _set_aside(path: str) -> str:
    """Rename a damaged file to ``path.damaged`` (or ``.damaged.N``), never over another."""
    k, aside = 0, path + ".damaged"
    while os.path.exists(aside):
        k += 1
        aside = f"{path}.damaged.{k}"
    os.replace(path, aside)
    return aside


# ---------------------------------------------------------------------------------------------
# the writer


class FieldWriter:
    """Writes named particle fields at output times to ``out_dir/fields.h5`` + ``fields.xdmf``.

    Collective: every rank of ``comm`` constructs it and calls :meth:`write` together. The
    series is kept monotonic in time: writing time ``t`` first removes stored outputs at times
    ``>= t``, so a restart (``append=True``) continues the file without duplicates; pass
    ``t_restart`` to drop them at once even if the first new output comes later. Outputs that a
    crash left incomplete are dropped on a restart; a file that HDF5 cannot open at all is kept
    as ``fields.h5.damaged`` (a one-line warning says so) and a new ``fields.h5`` is begun, so a
    crash during an output never blocks the restart from the last checkpoint.
    """

    def __init__(self, comm, out_dir: str, dim: int, names: list[str], append: bool = False,
                 t_restart: float | None = None):
        self.comm, self.dim = comm, int(dim)
        # x is the geometry of every grid, so it is always written, first
        self.names = ["x"] + [k for k in names if k != "x"]
        self.h5_path = os.path.join(out_dir, H5_NAME)
        self.xdmf_path = os.path.join(out_dir, XDMF_NAME)
        self._outputs: list[_Output] = []
        self._grids: dict = {}       # each output's XDMF grid text, by group (xdmf_text)
        resume = self._prepare(out_dir, append)
        if resume:
            with collective_file(comm, self.h5_path, "a", "continue the fields file",
                                 open_mpio) as f:
                self._outputs, broken = _scan(f)
                for name in broken:  # same file, same list on every rank: deleted collectively
                    del f[name]
                if t_restart is not None:
                    self._drop_from(f, float(comm.bcast(t_restart)))
        else:
            with collective_file(comm, self.h5_path, "w", "start the fields file", open_mpio):
                pass
        self._write_xdmf()

    def _prepare(self, out_dir: str, append: bool) -> bool:
        """Rank 0 makes the directory and checks an existing file; all ranks get the verdict."""
        verdict: tuple[bool, str | None] = (False, None)
        if self.comm.rank == 0:
            try:
                os.makedirs(out_dir, exist_ok=True)
            except OSError as exc:
                verdict = (False, f"{out_dir}: cannot create the directory: {first_line(exc)}")
            else:
                if append and os.path.exists(self.h5_path):
                    verdict = self._check_existing()
        resume, err = self.comm.bcast(verdict)
        if err:
            raise InputError(err)
        return resume

    def _check_existing(self) -> tuple[bool, str | None]:
        """Rank 0: (True, None) if the file can be continued; a damaged one is set aside.

        The file is first opened, scanned and rid of torn outputs by a separate serial process
        (:func:`cisph_par.h5scan.probe`): HDF5 can crash on damaged metadata, and only that
        process then dies."""
        reason = probe(self.h5_path)
        if reason is None:
            return True, None
        try:
            aside = _set_aside(self.h5_path)
        except OSError as exc:
            return False, (f"{self.h5_path}: cannot continue the fields file ({reason}) "
                           f"nor move it aside: {first_line(exc)}")
        print(f"cisph_par: warning: {self.h5_path} is damaged ({reason}); kept as {aside}, "
              "outputs continue in a new fields file", file=sys.stderr, flush=True)
        return False, None

    def _drop_from(self, f: h5py.File, t: float, group: str | None = None) -> None:
        """Delete stored outputs at times >= ``t`` (and ``group``), collectively."""
        doomed = {o.group for o in self._outputs if o.t >= t}
        if group is not None and group in f:
            doomed.add(group)
        for name in sorted(doomed):
            if name in f:
                del f[name]
        self._outputs = [o for o in self._outputs if o.group not in doomed]

    def _column(self, parts: "Particles", name: str) -> np.ndarray:
        """Owned rows of one field, vectors padded to 3 components, bools as uint8."""
        arr = parts.f[name][: parts.n_owned]
        if arr.dtype == np.bool_:
            arr = arr.astype(np.uint8)
        if arr.ndim == 2 and arr.shape[1] == self.dim and self.dim < 3:
            padded = np.zeros((len(arr), 3), arr.dtype)
            padded[:, : self.dim] = arr
            arr = padded
        return np.ascontiguousarray(arr)

    def write(self, t: float, step: int, parts: "Particles") -> None:
        """Write the owned rows of the named fields at time ``t`` (collective)."""
        missing = [k for k in self.names if k not in parts.f]
        if missing:
            raise KeyError(f"FieldWriter: particles have no field(s) {missing}")
        # attributes are written collectively and must agree: take rank 0's t and step
        t, step = self.comm.bcast((float(t), int(step)))
        cols = {k: self._column(parts, k) for k in self.names}
        sig = [(k, a.dtype.str, a.shape[1:]) for k, a in cols.items()]
        off, n_glob, n_loc = layout(self.comm, parts.n_owned, sig)
        group = f"step_{step:06d}"
        check_space(self.comm, self.h5_path, f"write the output at t = {t:.6g}",
                    sum(n_glob * a.dtype.itemsize * int(np.prod(a.shape[1:])) for a in cols.values()))
        with collective_file(self.comm, self.h5_path, "a", f"write the output at t = {t:.6g}",
                             open_mpio) as f:
            self._drop_from(f, t, group)
            self._ensure_polyvertex(f, n_glob, off, n_loc)
            grp = f.create_group(group)
            grp.attrs.update({"t": t, "step": step, "n": n_glob,
                              "fields": json.dumps(self.names)})
            for name, arr in cols.items():
                dset = grp.create_dataset(name, shape=(n_glob,) + arr.shape[1:], dtype=arr.dtype)
                write_rows(self.comm, dset, arr, off)
            f.flush()
        self._outputs.append(_Output(group, t, step, n_glob, sig))
        self._write_xdmf()

    def _ensure_polyvertex(self, f: h5py.File, n_glob: int, off: int, n_loc: int) -> None:
        """The connectivity 0..n-1 of an n-point Polyvertex grid, shared by all outputs of n."""
        name = f"polyvertex_{n_glob}"
        if name in f:
            return
        dset = f.create_dataset(name, shape=(n_glob, 1), dtype=np.int64)
        write_rows(self.comm, dset, np.arange(off, off + n_loc, dtype=np.int64)[:, None], off)

    def _write_xdmf(self) -> None:
        """Rank 0 replaces the XDMF index atomically, so a reader never sees half a file."""
        with agreed(self.comm, self.xdmf_path, "write the index"):
            if self.comm.rank == 0:
                tmp = self.xdmf_path + ".tmp"
                with open(tmp, "w") as fh:
                    fh.write(xdmf_text(self._outputs, grids=self._grids))
                os.replace(tmp, self.xdmf_path)

    @property
    def times(self) -> list[float]:
        """Times of the outputs stored so far, ascending."""
        return sorted(o.t for o in self._outputs)
