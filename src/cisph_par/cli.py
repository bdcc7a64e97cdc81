"""``python -m cisph_par run|rp|validate|sweep ...`` — also under ``mpirun -n N``.

Our own options use two dashes (``--out``, ``--set``); PETSc options use one (``-ppe_ksp_type
gmres``, ``-log_view``) and are handed to PETSc untouched, so the command line beats the
scene's ``[solver]`` defaults. Errors end with one line on stderr and the documented exit
status: 2 for bad input, 3 for a run that became unstable. An unexpected exception on any
rank aborts the whole MPI job, so no rank is left hanging in a collective call.
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback

from .errors import CisphError, InputError
from .petsc_options import _is_number

def split_petsc_args(argv: list) -> tuple:
    """Separate PETSc options (single dash + letter) from ours; keep their values with them."""
    ours, petsc = [], []
    k = 0
    while k < len(argv):
        a = argv[k]
        if a.startswith("-") and not a.startswith("--") and len(a) > 2 and a[1].isalpha():
            petsc.append(a)
            nxt = argv[k + 1] if k + 1 < len(argv) else None
            # a value, negative numbers included (-ppe_pc_gamg_threshold -1)
            if nxt is not None and (not nxt.startswith("-") or _is_number(nxt)) \
                    and not nxt.endswith(".toml"):
                petsc.append(nxt)
                k += 1
        elif a.startswith("-") and len(a) > 1 and (a[1].isdigit() or a[1] == "."):
            ours.append(a)          # a negative number belongs to the previous option
        else:
            ours.append(a)
        k += 1
    return ours, petsc


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m cisph_par",
        description="Compressible-incompressible SPH (Nair & Tomar) on PETSc and MPI. "
                    "PETSc options (-ppe_ksp_type, -ppe_pc_type, -log_view, ...) go after ours.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene")
    run.add_argument("scene", help="scene file (TOML)")
    run.add_argument("--out", help="run directory (default runs/<scene name>)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scene value, e.g. --set scene.dx=0.1 (repeatable)")
    run.add_argument("--restart", help="continue from a checkpoint file")
    run.add_argument("--overwrite", action="store_true",
                     help="replace the run already in --out (its files are removed first)")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    rp = sub.add_parser("rp", help="write the scene's Rayleigh-Plesset reference")
    rp.add_argument("scene")
    rp.add_argument("--out", help="output directory (default runs/<scene name>_rp)")
    rp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    val = sub.add_parser("validate", help="compare a finished run with its reference")
    val.add_argument("run_dir")
    sw = sub.add_parser("sweep", help="speed against error over resolutions")
    sw.add_argument("scene")
    sw.add_argument("--dx", required=True, help="comma-separated spacings, e.g. 0.1,0.07,0.05")
    sw.add_argument("--rtol", default=None, help="comma-separated PPE tolerances (default: the scene's)")
    sw.add_argument("--cfl", default=None,
                    help="comma-separated Courant numbers, time.cfl (default: the scene's; "
                         "a scene's own time.acoustic_cfl stays as it is)")
    sw.add_argument("--substeps", default=None,
                    help="comma-separated caps on the gas's sub-steps per liquid step, "
                         "time.substeps (default: the scene's)")
    sw.add_argument("--out", help="sweep directory (default runs/<scene name>_sweep)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--overwrite", action="store_true",
                    help="replace the runs already in the sweep directory")
    sw.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _scene_text(args, petsc_args: list, comm) -> str:
    """The scene file's text as rank 0 read it, the same on every rank (collective).

    Why: every rank must run the same scene. A launch that gives ranks different command
    lines (an MPMD launch) or different files under one path (node-local disks) would
    otherwise run one rank's scene with another rank's physics, or hang in a collective
    call. Different command lines are refused; the file is read once, by rank 0."""
    from . import config
    mine = (repr(sorted(vars(args).items())), tuple(petsc_args))
    lines = comm.allgather(mine)
    other = next((r for r, x in enumerate(lines) if x != lines[0]), None)
    if other is not None:
        raise InputError(f"rank {other} was given another command line than rank 0: every "
                         "rank must run the same scene with the same options")
    text, err = None, None
    if comm.rank == 0:
        try:
            text = config.read_text(args.scene)
        except InputError as exc:
            err = str(exc)
    text, err = comm.bcast((text, err))
    if err:
        raise InputError(err)
    return text


def _dispatch(args, petsc_args: list, comm) -> int:
    from . import config
    if args.command == "validate":
        from .validate import cmd_validate
        return cmd_validate(args.run_dir) if comm.rank == 0 else 0
    if getattr(args, "out", None) is not None and not args.out.strip():
        raise InputError("--out: must name a directory, got an empty string")
    cfg = config.load(args.scene, tuple(args.set), text=_scene_text(args, petsc_args, comm))
    if args.command == "rp":
        from .validate import cmd_rp
        out = args.out or f"runs/{cfg.scene.name}_rp"
        return cmd_rp(cfg, out) if comm.rank == 0 else 0
    if args.command == "run":
        from .runner import run
        return run(cfg, args, petsc_args, comm)
    if args.command == "sweep":
        from .sweep import cmd_sweep
        return cmd_sweep(cfg, args, petsc_args, comm)
    raise InputError(f"unknown command {args.command}")


def entry(argv: list | None = None) -> int:
    """The command's process: :func:`main`'s status, for ``sys.exit`` in ``__main__``. A
    process that abandoned an HDF5 file after a failed write ends here at once
    (``os._exit``): HDF5 would hang or crash closing it at exit (io/guard.py). Its one line
    is already printed."""
    code = main(argv)
    guard = sys.modules.get("cisph_par.io.guard")
    if guard is not None and guard.poisoned():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def main(argv: list | None = None) -> int:
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    ours, petsc_args = split_petsc_args(argv)
    parser = _parser()
    try:
        args = parser.parse_args(ours)
    except SystemExit as exc:          # argparse already printed its one-line usage error
        return 2 if exc.code not in (0, None) else 0
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    try:
        return _dispatch(args, petsc_args, comm)
    except CisphError as exc:
        # raised collectively (every rank reaches the same check), so no rank is left waiting
        if comm.rank == 0 or getattr(exc, "rank_local", False):
            where = f" (rank {comm.rank})" if comm.size > 1 and comm.rank else ""
            print(f"cisph_par: error{where}: {exc}", file=sys.stderr, flush=True)
        return exc.exit_code
    except KeyboardInterrupt:
        print("cisph_par: interrupted", file=sys.stderr, flush=True)
        return 130
    except Exception:
        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            print(f"cisph_par: unexpected error on rank {comm.rank}; aborting all ranks",
                  file=sys.stderr, flush=True)
            comm.Abort(1)
        return 1
