"""What a fields file (``fields.h5``) holds, read in a way a damaged file cannot crash the run.

Why a module of its own: it imports no MPI and no parallel h5py, so :func:`probe` can run it
in a separate serial process. HDF5 trusts a file's metadata; random bytes in it made the
restart of a run segfault inside h5py. The probe opens the file there, scans it and deletes the
outputs a crash left torn; if that process dies or fails, the run sets the file aside and
starts a new one, and itself never touched it.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass

PROBE_TIMEOUT = 120.0       # seconds: the scan reads only metadata


@dataclass
class Output:
    """What the XDMF index needs to know about one stored output time."""

    group: str
    t: float
    step: int
    n: int
    fields: list  # [(name, numpy dtype str, trailing shape tuple)]


def scan(f) -> tuple[list[Output], list[str]]:
    """The outputs stored in an existing fields file (for a restart), and the names of groups
    that a crash left incomplete (attributes or datasets missing, wrong row counts)."""
    import h5py
    outs, broken = [], []
    for name, grp in f.items():
        if not isinstance(grp, h5py.Group):
            continue
        try:
            t, step, n = float(grp.attrs["t"]), int(grp.attrs["step"]), int(grp.attrs["n"])
            fields = []
            for k in json.loads(grp.attrs["fields"]):
                dset = grp[k]
                if not isinstance(dset, h5py.Dataset) or dset.shape[0] != n:
                    raise ValueError(f"{name}/{k}: not a dataset of {n} rows")
                fields.append((k, dset.dtype.str, tuple(dset.shape[1:])))
        except Exception:  # KeyError, ValueError, a damaged object: the output is not usable
            broken.append(name)
            continue
        outs.append(Output(name, t, step, n, fields))
    return sorted(outs, key=lambda o: o.t), broken


def repair(path: str) -> None:
    """Open ``path``, scan it and delete its torn outputs (serial; run by :func:`probe`)."""
    import h5py
    with h5py.File(path, "a") as f:
        _, broken = scan(f)
        for name in broken:
            del f[name]
        for name in f:              # what is left must scan clean
            f[name].attrs.keys()
        scan(f)


def probe(path: str) -> str | None:
    """None if ``path`` can be continued (torn outputs removed), else why not (one line).

    Runs :func:`repair` in a child Python without MPI: the child gets none of the MPI
    launcher's variables, so it loads the serial h5py and cannot join or disturb the job."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PRTE_", "MPI_", "HYDRA_", "PMI_"))
           and k != "H5PY_ALWAYS_USE_MPI"}
    src = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    code = "import sys\nfrom cisph_par.h5scan import repair\nrepair(sys.argv[1])\n"
    try:
        p = subprocess.run([sys.executable, "-c", code, path], capture_output=True, text=True,
                           env=env, timeout=PROBE_TIMEOUT)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot be checked: {exc}"
    if p.returncode == 0:
        return None
    if p.returncode < 0:
        return f"HDF5 crashed reading it (signal {-p.returncode})"
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"its check failed (exit {p.returncode})"
