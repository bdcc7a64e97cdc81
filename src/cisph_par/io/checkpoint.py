"""Checkpoint and restart: every owned field of the particle store in one HDF5 file.

Layout (version 2)::

    bytes 0..55     integrity header in the HDF5 user block: magic, version, file length and
                    a BLAKE2b digest of every byte after the header (:func:`file_digest`)
    /            attrs format="cisph_par.checkpoint", version=2, n (global rows), dim,
                       meta (JSON string: t, step, scene, scene hash, dt, ...)
    /fields/NAME (n, ...) one dataset per entry of ``Particles.f``, its own dtype and shape;
                       attrs vector (bool), checksum (uint64)

Why the whole-file digest: HDF5 parses a damaged file's metadata with little checking (random
bytes in its first kilobytes made it crash or hang), so a restart checks every byte first and
only then lets HDF5 read the file; the metadata (the time, the scene) is covered too. The
field checksums are a position-weighted sum of each field's 64-bit words over the global rows,
independent of the rank count, checked again after the parallel read. Saving goes to
``path + ".tmp"``, which rank 0 renames over ``path`` only once it is complete and its header
written, so a crash or a failed write at any moment leaves the previous checkpoint intact.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
import sys
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError, OutputFailure
from .fields import first_line, h5py, layout, open_mpio, write_rows
from .guard import agreed, check_space, collective_file

if TYPE_CHECKING:
    from ..particles import Particles

FORMAT = "cisph_par.checkpoint"
VERSION = 2
USERBLOCK = 512                 # HDF5 skips it; the integrity header lives in its first bytes
MAGIC = b"CISPHCKP"
_HEADER = struct.Struct("<8sIIQ32s")   # magic, version, reserved, file length, digest
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
CHUNK = 1 << 23                 # digest blocks of 8 MiB, hashed in parallel on save
_MIX = np.uint64(0x9E3779B97F4A7C15)  # golden-ratio constant: spreads row indices over 64 bits


def _checksum(arr: np.ndarray, row0: int) -> np.uint64:
    """Position-weighted sum (mod 2**64) of the words of rows ``row0...`` of a field.

    Each word is multiplied by an odd weight that depends on its global position, so changing
    any single word changes the sum, and partial sums from any split of the rows add up.
    """
    arr = np.ascontiguousarray(arr)
    arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)  # bytes independent of host order
    n = len(arr)
    if n == 0:
        return np.uint64(0)
    raw = arr.reshape(n, -1).view(np.uint8).reshape(n, -1)
    words = raw.view("<u8") if raw.shape[1] % 8 == 0 else raw.astype(np.uint64)
    w = np.uint64(words.shape[1])
    pos = np.arange(row0, row0 + n, dtype=np.uint64)[:, None] * w + np.arange(w, dtype=np.uint64)
    weights = (pos * _MIX) | np.uint64(1)
    with np.errstate(over="ignore"):
        return np.sum(words.astype(np.uint64) * weights, dtype=np.uint64)


def _global_checksums(comm, fields: dict, row0: int) -> np.ndarray:
    """Checksums of all fields (in dict order) summed over the ranks of ``comm``."""
    from mpi4py import MPI

    local = np.array([_checksum(a, row0) for a in fields.values()], dtype=np.uint64)
    total = np.zeros_like(local)
    comm.Allreduce(local, total, op=MPI.SUM)  # unsigned sums wrap mod 2**64, as wanted
    return total


def _check_target(comm, path: str) -> None:
    """Rank 0 checks the directory exists; every rank raises the same InputError if not."""
    err = None
    if comm.rank == 0:
        parent = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(parent):
            err = f"{path}: cannot write checkpoint: directory {parent} does not exist"
    err = comm.bcast(err)
    if err:
        raise InputError(err)


def _block_digests(path: str, length: int, blocks) -> dict:
    """{k: BLAKE2b of bytes [header + k CHUNK, header + (k + 1) CHUNK)} for the given blocks."""
    out = {}
    with open(path, "rb") as fh:
        for k in blocks:
            lo = _HEADER.size + k * CHUNK
            fh.seek(lo)
            h = hashlib.blake2b(digest_size=32)
            left = min(CHUNK, length - lo)
            while left > 0:
                buf = fh.read(min(left, 1 << 20))
                if not buf:
                    raise ValueError(f"file ends at byte {length - left}, its header says {length}")
                h.update(buf)
                left -= len(buf)
            out[k] = h.digest()
    return out


def _n_blocks(length: int) -> int:
    return max(0, -(-(length - _HEADER.size) // CHUNK))


def file_digest(blocks: dict, length: int) -> bytes:
    """The file's digest: BLAKE2b over its length and its blocks' digests in order. Why blocks:
    the ranks hash their share of a large file in parallel on save; a restart recomputes the
    same value serially, so it does not depend on the rank count."""
    h = hashlib.blake2b(struct.pack("<Q", length), digest_size=32)
    for k in range(_n_blocks(length)):
        h.update(blocks[k])
    return h.digest()


def _seal(comm, tmp: str) -> None:
    """Write the integrity header of the closed file ``tmp`` (collective: blocks per rank)."""
    with agreed(comm, tmp, "seal the checkpoint"):
        length = os.path.getsize(tmp)
        mine = _block_digests(tmp, length, range(comm.rank, _n_blocks(length), comm.size))
    blocks = {}
    for part in comm.gather(mine, root=0) or []:    # rank 0 gets the list, the others None
        blocks.update(part)
    with agreed(comm, tmp, "seal the checkpoint"):
        if comm.rank == 0:
            head = _HEADER.pack(MAGIC, VERSION, 0, length, file_digest(blocks, length))
            with open(tmp, "r+b") as fh:
                fh.write(head)


def verify_file(path: str) -> bool:
    """Check ``path``'s integrity header and digest before HDF5 reads it (serial). True when
    verified; False for a version-1 checkpoint, which has no header; ValueError if damaged."""
    with open(path, "rb") as fh:
        head = fh.read(_HEADER.size)
    if head.startswith(HDF5_SIGNATURE):
        return False
    if len(head) < _HEADER.size:
        raise ValueError(f"only {len(head)} bytes")
    magic, version, _, length, digest = _HEADER.unpack(head)
    if magic != MAGIC:
        raise ValueError("no checkpoint header (damaged or not a checkpoint)")
    if version != VERSION:
        raise ValueError(f"checkpoint version {version}, expected {VERSION}")
    size = os.path.getsize(path)
    if size != length:
        raise ValueError(f"{size} bytes, its header says {length} (truncated or damaged)")
    if file_digest(_block_digests(path, length, range(_n_blocks(length))), length) != digest:
        raise ValueError("its bytes do not match its digest (corrupt file)")
    return True


def _fields_of(comm, parts: "Particles", f, fields: dict, sums, off: int, n_glob: int,
               meta_json: str) -> None:
    """The datasets and attributes of one checkpoint, written collectively into ``f``."""
    f.attrs.update({"format": FORMAT, "version": VERSION, "n": n_glob,
                    "dim": int(parts.dim), "meta": meta_json})
    grp = f.create_group("fields")
    for (name, arr), chk in zip(fields.items(), sums):
        dset = grp.create_dataset(name, shape=(n_glob,) + arr.shape[1:], dtype=arr.dtype)
        dset.attrs["vector"] = bool(parts.kinds.get(name, (None, arr.ndim == 2))[1])
        dset.attrs["checksum"] = chk
        write_rows(comm, dset, arr, off)


def _opener(path: str, mode: str, comm):
    return open_mpio(path, mode, comm, userblock_size=USERBLOCK)


def save_checkpoint(comm, path: str, parts: "Particles", meta: dict) -> None:
    """Write every owned field of ``parts`` and ``meta`` to ``path`` (collective, atomic).

    A write that fails on any rank raises :class:`OutputFailure` on every rank; the partial
    ``.tmp`` is removed (it may be what filled the disk) and the previous checkpoint kept."""
    # every rank serialises (so a bad meta raises everywhere), rank 0's text is stored
    meta_json = comm.bcast(json.dumps(meta, sort_keys=True))
    n = parts.n_owned
    fields = {k: np.ascontiguousarray(v[:n]) for k, v in parts.f.items()}
    sig = [(k, a.dtype.str, a.shape[1:]) for k, a in fields.items()]
    off, n_glob, _ = layout(comm, n, sig)
    sums = _global_checksums(comm, fields, off)
    _check_target(comm, path)
    tmp = path + ".tmp"
    check_space(comm, tmp, "write the checkpoint",
                sum(n_glob * a.dtype.itemsize * int(np.prod(a.shape[1:])) for a in fields.values()))
    try:
        with collective_file(comm, tmp, "w", "write the checkpoint", _opener) as f:
            _fields_of(comm, parts, f, fields, sums, off, n_glob, meta_json)
        _seal(comm, tmp)
    except OutputFailure:
        if comm.rank == 0:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        raise
    comm.Barrier()  # every rank has closed the file before it is renamed
    with agreed(comm, path, "write the checkpoint"):
        if comm.rank == 0:
            _durable_replace(tmp, path)


def _durable_replace(tmp: str, path: str) -> None:
    """fsync ``tmp``, rename it over ``path`` and fsync the directory (survives power loss)."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    dfd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def _inspect(path: str) -> dict:
    """Layout of a checkpoint file (serial); raises ValueError naming what is wrong."""
    if not os.path.exists(path):
        raise FileNotFoundError("no such file")
    if os.path.isdir(path):
        raise IsADirectoryError("is a directory")
    if not verify_file(path):
        print(f"cisph_par: warning: {path}: a version-1 checkpoint, without a whole-file "
              "digest: its bytes cannot be checked before HDF5 reads them", file=sys.stderr,
              flush=True)
    try:
        f = h5py.File(path, "r")
    except Exception as exc:  # h5py raises OSError, but a damaged file can surface otherwise
        raise ValueError(f"not a readable HDF5 file ({first_line(exc)})") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError("not a cisph_par checkpoint (no format attribute)")
        if int(f.attrs.get("version", -1)) not in (1, VERSION):
            raise ValueError(f"checkpoint version {f.attrs.get('version')}, expected {VERSION}")
        if "meta" not in f.attrs or "n" not in f.attrs:
            raise ValueError("no meta or n attribute")
        meta = json.loads(f.attrs["meta"])
        if not isinstance(meta, dict):
            raise ValueError("meta attribute is not a JSON object")
        n = int(f.attrs["n"])
        grp = f.get("fields")
        if not isinstance(grp, h5py.Group) or "gid" not in grp:
            raise ValueError("no /fields/gid dataset")
        names, sums = [], []
        for name, dset in grp.items():
            if not isinstance(dset, h5py.Dataset) or dset.ndim < 1 or dset.shape[0] != n:
                raise ValueError(f"/fields/{name} is not a dataset of {n} rows")
            if "checksum" not in dset.attrs:
                raise ValueError(f"/fields/{name} has no checksum")
            names.append(name)
            sums.append(np.uint64(dset.attrs["checksum"]))
    return {"n": n, "names": names, "sums": np.array(sums, np.uint64), "meta": meta}


def _inspect_verdict(path: str) -> tuple[dict | None, str | None]:
    """(layout, None) or (None, one-line error message) — never raises."""
    try:
        return _inspect(path), None
    except (FileNotFoundError, IsADirectoryError) as exc:  # no file at all to judge
        return None, f"{path}: {exc}"
    except Exception as exc:  # whatever went wrong, it must become a clean message on all ranks
        return None, f"{path}: not a valid checkpoint: {first_line(exc)}"


def checkpoint_meta(path: str) -> dict:
    """The ``meta`` dict of a checkpoint (serial); InputError if the file is not one."""
    info, err = _inspect_verdict(path)
    if err:
        raise InputError(err)
    return info["meta"]


def _read_block(path: str, names: list, lo: int, hi: int) -> dict:
    # serial driver on purpose: no collective call, so a failure on one rank cannot hang others
    with h5py.File(path, "r") as f:
        return {k: f["fields"][k][lo:hi] for k in names}


def load_checkpoint(comm, path: str) -> tuple[dict, dict]:
    """This rank's share of a checkpoint: (fields, meta). Collective; any number of ranks.

    Rank r gets the contiguous block of global rows ``[r n / size, (r + 1) n / size)``; the
    caller re-decomposes and migrates. A missing or invalid file raises the same
    :class:`InputError` (one line, naming ``path``) on every rank.
    """
    info, err = comm.bcast(_inspect_verdict(path) if comm.rank == 0 else None)
    if err:
        raise InputError(err)
    n, size, rank = info["n"], comm.size, comm.rank
    lo, hi = rank * n // size, (rank + 1) * n // size
    fields, err = {}, None
    try:
        fields = _read_block(path, info["names"], lo, hi)
    except Exception as exc:  # reported collectively below
        err = f"{path}: not a valid checkpoint: {first_line(exc)}"
    errs = [e for e in comm.allgather(err) if e]
    if errs:
        raise InputError(errs[0])
    bad = [k for k, a, b in zip(info["names"], _global_checksums(comm, fields, lo), info["sums"])
           if a != b]
    if bad:
        raise InputError(f"{path}: not a valid checkpoint: field(s) {', '.join(bad)} "
                         "fail their checksum (corrupt file)")
    return fields, info["meta"]
