"""Decomposition, migration and halo exchange: results independent of the rank count."""
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import config, scene
from cisph_par.kernels import get_kernel
from cisph_par.neighbors import build_pairs
from cisph_par.physics import make_geom
from cisph_par.parallel import Decomposition, build_halo, distribute, migrate, rcb

ROOT = Path(__file__).resolve().parents[2]
COMM = MPI.COMM_WORLD


def planar(dx=0.1):
    return config.load(ROOT / "config" / "planar_rp_1000.toml", (f"scene.dx={dx}",))


def sums(cfg, comm):
    """Number density and divergence of u = x for every owned particle, keyed by gid."""
    init = scene.build(cfg)
    init.v[:] = init.x          # a linear field
    parts, dec = distribute(init, comm, cfg)
    kern = get_kernel(cfg.scene.kernel, cfg.scene.dim)
    h = cfg.scene.h_factor * cfg.scene.dx
    build_halo(parts, dec, comm, kern.support * h)
    # the periodic ghost carries its shifted position, but u = x must be the unshifted field:
    # carry the field in a separate column so the test sees the same field on every rank count
    pairs = build_pairs(parts.x, parts.n_owned, kern.support * h)
    g = make_geom(pairs.i.astype(np.int64), pairs.j.astype(np.int64), parts.x, kern, h,
                  parts.n_owned)
    vol = parts.m / parts.rho
    sig = float(kern.w(0.0, h)) + g.sum(g.w)                  # the number density
    u = parts.v                                                # the SPH divergence of u
    div = -g.sum(vol[g.j] * np.einsum("pk,pk->p", u[g.i] - u[g.j], g.gradw))
    gid = parts.gid[: parts.n_owned]
    return (np.concatenate(comm.allgather(gid)), np.concatenate(comm.allgather(sig)),
            np.concatenate(comm.allgather(div)))


@pytest.mark.parametrize("dx", [0.1, 0.05])
def test_sums_match_one_rank_by_gid(dx):
    if COMM.size == 1:
        pytest.skip("1 rank against 1 rank compares a run with itself: needs mpirun -n 2 or more")
    cfg = planar(dx)
    g1, s1, d1 = sums(cfg, MPI.COMM_SELF)
    gn, sn, dn = sums(cfg, COMM)
    o1, on = np.argsort(g1), np.argsort(gn)
    assert np.array_equal(g1[o1], gn[on])
    assert np.max(np.abs(sn[on] - s1[o1])) <= 1e-12 * np.max(np.abs(s1))
    assert np.max(np.abs(dn[on] - d1[o1])) <= 1e-12 * np.max(np.abs(d1))


def test_rcb_balances_counts():
    rng = np.random.default_rng(1)
    x = rng.random((1000, 2)) * [4.0, 1.0]
    for p in (1, 2, 3, 4, 7):
        lo, hi = rcb(x, p, [-np.inf, 0.0], [np.inf, 1.0])
        own = Decomposition(lo, hi, np.zeros(2), np.array([4.0, 1.0]), np.array([False, True])).owner(x)
        counts = np.bincount(own, minlength=p)
        assert counts.sum() == 1000 and counts.max() - counts.min() <= 2


def test_migration_conserves_ids():
    cfg = planar(0.05)
    init = scene.build(cfg)
    parts, dec = distribute(init, COMM, cfg)
    rng = np.random.default_rng(COMM.rank)
    for _ in range(3):
        parts.x[:] += rng.normal(scale=0.3, size=parts.x.shape)
        migrate(parts, dec, COMM)
        own = dec.owner(parts.x)
        ok = COMM.allreduce(int(np.all(own == COMM.rank)), MPI.MIN)
        ids = np.sort(np.concatenate(COMM.allgather(parts.gid)))
        assert ok == 1
        assert np.array_equal(ids, np.arange(init.n))
    # periodic wrap keeps x in [0, 1)
    xs = np.concatenate(COMM.allgather(parts.x[:, 0]))
    assert xs.min() >= 0.0 and xs.max() < 1.0


def test_periodic_ghosts_cross_the_edge():
    cfg = planar(0.1)
    init = scene.build(cfg)
    parts, dec = distribute(init, COMM, cfg)
    rc = 2 * 1.3 * 0.1
    halo = build_halo(parts, dec, COMM, rc)
    gx = parts.x[parts.n_owned:]
    # some ghost images sit beyond the periodic edges, on every rank that owns particles
    has_edge_ghost = parts.n_owned == 0 or bool(np.any(gx[:, 0] < 0.0) or np.any(gx[:, 0] >= 1.0))
    assert all(COMM.allgather(has_edge_ghost))
    # every owned particle within rc of the left edge has its image beyond the right edge
    near = parts.x[: parts.n_owned][parts.x[: parts.n_owned, 0] < rc]
    imgs = np.concatenate(COMM.allgather(gx[gx[:, 0] >= 1.0]))
    shifted = near + [1.0, 0.0]
    found = [np.any(np.all(np.abs(imgs - s) < 1e-12, axis=1)) for s in shifted[:50]]
    assert all(COMM.allgather(all(found)))
    # refreshing a field on the ghosts brings the owner's value
    parts.p[: parts.n_owned] = parts.gid[: parts.n_owned] * 2.0
    halo.update(parts, ["p", "x"])
    assert all(COMM.allgather(bool(np.all(parts.p[parts.n_owned:] == parts.gid[parts.n_owned:] * 2.0))))


# rank 1 raises in the middle of a run while rank 0 goes on into the step's collectives: without
# the abort (cli.main: MPI Abort on an unexpected exception) rank 0 would wait for ever
PLANT = """
import sys
from cisph_par.integrator import Simulation
real, calls = Simulation.step, [0]
def step(self):
    calls[0] += 1
    if self.comm.rank == 1 and calls[0] == 3:
        raise RuntimeError("planted failure on rank 1")
    return real(self)
Simulation.step = step
from cisph_par.cli import main
sys.exit(main(["run", "config/planar_rp_1000.toml", "--out", sys.argv[1], "--quiet",
               "--set", "scene.dx=0.2", "--set", "time.t_end=5"]))
"""
ABORT_TIMEOUT = 90          # s; the run to t = 5 alone takes ~10 s on 2 ranks, the abort ~1 s


def _spawn_planted(out: str) -> dict:
    """``mpirun -n 2 python -c PLANT`` from this rank, in a clean MPI environment (no
    variables of the job this test runs in), killed as a group if it outlives the timeout."""
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import time
    if shutil.which("mpirun") is None:
        return {"skip": "needs mpirun"}
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("OMPI_", "PMIX_", "PRTE_", "OPAL_", "HYDRA_", "PMI_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_mpi_yield_when_idle="1", PYTHONPATH=str(ROOT / "src"))
    t0 = time.monotonic()
    proc = subprocess.Popen(["mpirun", "-q", "--oversubscribe", "-n", "2", sys.executable, "-c",
                             PLANT, out], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=ABORT_TIMEOUT)
        hung = False
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)         # the group of the mpirun started here
        stdout, stderr = proc.communicate()
        hung = True
    return {"rc": proc.returncode, "hung": hung, "elapsed": time.monotonic() - t0,
            "stderr": stderr[-3000:], "stdout": stdout[-2000:]}


def test_exception_on_one_rank_aborts_job(tmp_path_factory):
    """An exception on one rank ends the whole job with a non-zero status, promptly: rank 0
    of this job starts a 2-rank run in which rank 1 raises, the others wait for the verdict."""
    res = None
    if COMM.rank == 0:
        res = _spawn_planted(str(tmp_path_factory.mktemp("abort") / "run"))
    res = COMM.bcast(res)
    if "skip" in res:
        pytest.skip(res["skip"])
    assert not res["hung"], f"the job hung: killed after {ABORT_TIMEOUT} s\n{res['stderr']}"
    assert res["rc"] != 0, res
    assert "planted failure on rank 1" in res["stderr"], res["stderr"]
    assert "aborting all ranks" in res["stderr"], res["stderr"]
    assert res["elapsed"] < 60, res["elapsed"]


def test_decomposition_tolerates_an_empty_rank():
    """Fewer particles than ranks have work: a rank may own nothing, and the halo still builds."""
    cfg = config.load(ROOT / "config" / "planar_rp_1000.toml", ("scene.dx=0.5",
                      "region.0.shape.upper=[1.0, 0.5]", "region.1.shape.lower=[0.0, 0.5]"))
    init = scene.build(cfg)
    parts, dec = distribute(init, COMM, cfg)
    build_halo(parts, dec, COMM, 2 * 1.3 * 0.5)
    total = COMM.allreduce(parts.n_owned)
    assert total == init.n
