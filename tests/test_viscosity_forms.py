"""The liquid's viscous forms and the viscous term across the gas–liquid interface: the stress
form ([phase.liquid] viscous_form = "stress") is exact for a linear field, gives mu lap u in
the bulk with its Laplacian share, and dissipates a potential flow's 2 mu e:e; the interface
term ([physics] interface_viscosity) uses the harmonic-mean viscosity and conserves momentum
between the phases; both are off by default."""
import numpy as np
import pytest
from mpi4py import MPI

from cisph_par import GAS, LIQUID, config
from cisph_par.integrator import Simulation
from cisph_par.physics.model import StepState
from cisph_par.physics.phases import STRESS_LAPLACIAN_SHARE
from cisph_par.physics.viscosity import StressViscosity, Viscosity, interface_nu, liquid_stress


def _layers(interface_viscosity: bool, gas_form: str = "laplacian") -> Simulation:
    """Gas below liquid, periodic along x, no walls; mu_gas = 1, mu_liquid = 10."""
    raw = {"scene": {"name": "layers", "dim": 2, "dx": 0.1},
           "domain": {"lower": [0.0, 0.0], "upper": [1.0, 2.0], "periodic": [True, False]},
           "region": [{"phase": "gas", "shape": {"type": "box", "lower": [0.0, 0.0],
                                                   "upper": [1.0, 1.0]}},
                      {"phase": "liquid", "shape": {"type": "box", "lower": [0.0, 1.0],
                                                      "upper": [1.0, 2.0]}}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1000.0, "nu": 0.01},
                     "gas": {"model": "isothermal", "rho": 100.0, "c": 10.0, "nu": 0.01,
                             "viscous_form": gas_form}},
           "physics": {"interface_viscosity": interface_viscosity},
           "ambient": {"p0": 10000.0}, "time": {"t_end": 1.0, "output_interval": 0.5},
           "output": {"diagnostics": ["conservation"]}}
    return Simulation(config.from_dict(raw), MPI.COMM_SELF, [])


def _viscous(sim: Simulation) -> np.ndarray:
    st = StepState(sim.geom(), 1e-3, 0.0)
    st.vol = sim.parts.m / sim.parts.rho
    model = next(m for m in sim.models if isinstance(m, Viscosity))
    return model.accel(sim, st)


def test_harmonic_mean():
    assert interface_nu(1.0, 10.0, 100.0) == pytest.approx(2 * 10 / 11 / 100)
    assert interface_nu(10.0, 1.0, 1000.0) == pytest.approx(2 * 10 / 11 / 1000)
    assert interface_nu(0.0, 10.0, 1.0) == 0.0


def test_shear_across_the_interface_conserves_momentum():
    """A shear flow u_x = sin(y): with the term on, the gas row and the liquid row of each
    cross pair feel equal and opposite forces ``2 mu_ab m_a m_b / (rho_a rho_b) F_ab u_ab``
    (each row's acceleration is that over its mass, its phase's lattice moment and
    ``rho_phase / rho_a``), so their weighted sum is zero; the interface rows feel each other;
    with it off (the default) the rows feel only their own phase."""
    on, off = _layers(True), _layers(False)
    for sim in (on, off):
        p = sim.parts
        p.v[:, 0] = np.sin(p.x[:, 1])
        sim.halo.update(p, ["v"])
    a_on, a_off = _viscous(on), _viscous(off)
    n = on.parts.n_owned
    ph, y = on.parts.phase[:n], on.parts.x[:n, 1]
    rho_phase = np.where(ph == GAS, 100.0, 1000.0)
    weight = on.parts.m[:n] * on.moment * rho_phase / on.parts.rho[:n]
    cross = (a_on - a_off) * weight[:, None]
    assert np.abs(cross.sum(axis=0)).max() < 1e-12 * np.abs(cross).sum()
    assert np.abs(cross).sum() > 0
    near = (np.abs(y - 1.0) < 0.2) & ((ph == GAS) | (ph == LIQUID))
    far = np.abs(y - 1.0) > 0.5
    assert np.abs(a_on[near] - a_off[near]).max() > 1e-3 * np.abs(a_on[near]).max()
    np.testing.assert_allclose(a_on[far], a_off[far], rtol=0, atol=1e-15)


def _liquid(shape: dict, dx: float, form: str = "stress", nu: float = 0.01) -> Simulation:
    raw = {"scene": {"name": "visc", "dim": 2, "dx": dx},
           "domain": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]},
           "region": [{"phase": "liquid", "shape": shape}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1000.0, "nu": nu,
                                "viscous_form": form}},
           "ambient": {"p0": 0.0}, "time": {"t_end": 1.0, "output_interval": 0.5},
           "output": {"diagnostics": ["conservation"]}}
    return Simulation(config.from_dict(raw), MPI.COMM_SELF, [])


def _accels(sim: Simulation) -> tuple:
    """(the stress model's acceleration, the Laplacian's) of the present velocities."""
    st = StepState(sim.geom(), 1e-3, 0.0)
    st.vol = sim.parts.m / sim.parts.rho
    stress = next(m for m in sim.models if isinstance(m, StressViscosity)).accel(sim, st)
    lap = next((m for m in sim.models if isinstance(m, Viscosity)), None)
    return stress, (lap.accel(sim, st) if lap is not None else 0.0 * stress)


BOX = {"type": "box", "lower": [-0.5, -0.5], "upper": [0.5, 0.5]}
DISC = {"type": "circle", "center": [0.0, 0.0], "radius": 0.5}


def test_stress_of_a_linear_field_is_exact_on_a_disordered_support():
    sim = _liquid(BOX, 0.05)
    p, n = sim.parts, sim.parts.n_owned
    p.x[:n] += np.random.default_rng(2).normal(scale=0.15 * sim.dx, size=(n, 2))
    sim.rebuild()
    A = np.array([[0.4, 1.3], [-0.2, -0.4]])
    p.v[:] = p.x @ A.T
    inner = np.all(np.abs(p.x[:n]) < 0.3, axis=1)
    mu = 0.01 * 1000.0
    sig = liquid_stress(sim.geom(), p.v, p.m / p.rho, np.ones(n, bool), mu,
                        np.zeros(len(sim.pi), bool))
    np.testing.assert_allclose(sig[inner], np.broadcast_to(mu * (A + A.T), sig[inner].shape),
                               rtol=0, atol=1e-10 * mu)


def test_bulk_force_is_nu_lap_u():
    """u_x = y^2: lap u = (2, 0). The stress share and the Laplacian share add up to nu lap u
    in the bulk (the square lattice: both second order)."""
    sim = _liquid(BOX, 0.025)
    p, n = sim.parts, sim.parts.n_owned
    p.v[:, 0] = p.x[:, 1] ** 2
    p.v[:, 1] = 0.0
    stress, lap = _accels(sim)
    inner = np.all(np.abs(p.x[:n]) < 0.3, axis=1)
    total = (stress + lap)[inner]
    np.testing.assert_allclose(total[:, 0], 2 * 0.01, rtol=0.02)
    np.testing.assert_allclose(total[:, 1], 0.0, atol=1e-3 * 0.02)
    share = np.median(lap[inner][:, 0]) / np.median(total[:, 0])
    assert share == pytest.approx(STRESS_LAPLACIAN_SHARE, rel=0.05)


def test_potential_flow_dissipates_two_mu_e_e():
    """A disc in the strain u = (x, -y) (e = diag(1, -1), e:e = 2): the stress form's power
    -sum m_a u_a . a_a is the potential flow's 2 mu int e:e = 4 mu pi R^2, its traction-free
    rim included; the Laplacian form's is about half of it (docs/method.md, "Viscosity")."""
    sim = _liquid(DISC, 0.025)
    p, n = sim.parts, sim.parts.n_owned
    p.v[:, 0], p.v[:, 1] = p.x[:, 0], -p.x[:, 1]
    stress, lap = _accels(sim)
    m, u = p.m[:n], p.v[:n]
    mu = 0.01 * 1000.0
    exact = 4 * mu * np.pi * 0.25
    power_stress = -np.sum(m[:, None] * u * stress) / (1 - STRESS_LAPLACIAN_SHARE)
    power_lap = -np.sum(m[:, None] * u * lap) / STRESS_LAPLACIAN_SHARE
    assert power_stress == pytest.approx(exact, rel=0.05)
    assert 0.3 < power_lap / exact < 0.7


def _gas_layers(form: str) -> Simulation:
    """:func:`_layers` without the interface term, the gas's viscous form ``form``."""
    return _layers(False, form)


@pytest.mark.parametrize("form", ["laplacian", "corrected"])
def test_the_gas_corrected_form_leaves_no_force_on_a_linear_field(form):
    """u = (0.2 y, -0.3 y), a compression with shear, linear (periodic in x): the Laplacian
    form pushes the gas rows next to the liquid (their sums see the gas only); the corrected
    form, the Laplacian less its linear part, leaves nothing in any gas row. The liquid's
    rows are the Laplacian's either way."""
    sims = {f: _gas_layers(f) for f in ("laplacian", form)}
    acc = {}
    for f, sim in sims.items():
        p = sim.parts
        p.v[:, 0], p.v[:, 1] = 0.2 * p.x[:, 1], -0.3 * p.x[:, 1]
        sim.halo.update(p, ["v"])
        acc[f] = _viscous(sim)
    n = sims[form].parts.n_owned
    gas = sims[form].parts.phase[:n] == GAS
    if form == "laplacian":
        assert np.abs(acc[form][gas]).max() > 1e-3
    else:
        assert np.abs(acc[form][gas]).max() < 1e-12
    np.testing.assert_allclose(acc[form][~gas], acc["laplacian"][~gas], rtol=0, atol=1e-15)


def test_the_gas_corrected_form_damps_noise_and_conserves_momentum():
    """Random velocities: the corrected form still dissipates (``sum m u . a < 0``), at least
    80% of the Laplacian's power (the noise is not linear), and the gas's pair forces stay
    equal and opposite (the pair-averaged gradient): the gas's total force is zero."""
    power = {}
    for form in ("laplacian", "corrected"):
        sim = _gas_layers(form)
        p, n = sim.parts, sim.parts.n_owned
        p.v[:] = np.random.default_rng(3).normal(scale=1e-2, size=p.v.shape)
        sim.halo.update(p, ["v"])
        a = _viscous(sim)
        gas = p.phase[:n] == GAS
        f = p.m[:n, None] * a
        assert np.abs(f[gas].sum(axis=0)).max() < 1e-9 * np.abs(f[gas]).sum(), form
        power[form] = np.sum(f[gas] * p.v[:n][gas])
    assert power["laplacian"] < 0 and power["corrected"] < 0
    assert power["corrected"] / power["laplacian"] > 0.8


@pytest.mark.parametrize("phase, form", [("gas", "stress"), ("liquid", "corrected")])
def test_each_phase_takes_only_its_own_viscous_forms(phase, form):
    from cisph_par.errors import InputError
    raw = {"scene": {"name": "forms", "dim": 2, "dx": 0.1},
           "domain": {"lower": [0.0, 0.0], "upper": [1.0, 2.0]},
           "region": [{"phase": "gas", "shape": {"type": "box", "lower": [0.0, 0.0],
                                                   "upper": [1.0, 1.0]}},
                      {"phase": "liquid", "shape": {"type": "box", "lower": [0.0, 1.0],
                                                      "upper": [1.0, 2.0]}}],
           "phase": {"liquid": {"model": "incompressible", "rho": 1000.0},
                     "gas": {"model": "isothermal", "rho": 1.0, "c": 10.0}},
           "ambient": {"p0": 100.0}, "time": {"t_end": 1.0, "output_interval": 0.5}}
    raw["phase"][phase]["viscous_form"] = form
    with pytest.raises(InputError, match="viscous_form"):
        config.from_dict(raw)
