"""The DMT normal law (jaxdem/device/contact/normal/dmt.py): one file registered by name, and its test.

Closed forms: F_DMT = F_Hertz - 4 pi gamma R*, dU/d delta = F, gamma = 0 is Hertz; in a run a sphere
settles on a plate where F_Hertz(delta) = F_c + m g, and a case file with model = "dmt" runs.
"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import R, SMALL_CASE, build, run_until
from jaxdem.host.config import load_case
from jaxdem.device.contact.force_model import ForceModel, PairProperties, elastic_normal_force, pair_force
from jaxdem.device.contact.geometry import ContactGeometry
from jaxdem.device.contact.normal.dmt import equilibrium_overlap_dmt, normal_force_dmt, pull_off_force_dmt
from jaxdem.device.contact.normal.hertz import normal_force_hertz
from jaxdem.device.contact.registry import NORMAL_LAWS, model_names
from jaxdem.host.io import load_run
from jaxdem.device.materials import Material, effective_youngs_modulus, sphere_mass

E_STAR = effective_youngs_modulus(5e6, 0.3, 5e6, 0.3)
R_STAR = 0.91e-6
GAMMA = 0.004


def _props(gamma=GAMMA, friction=0.5):
    f = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    return PairProperties(r_eff=f(R_STAR), m_eff=f(1e-13), E_eff=f(E_STAR), G_eff=f(E_STAR / 2.6), gamma=f(gamma),
                          restitution=f(0.5), friction=f(friction), d_min=f(1.65e-10), d_max=f(1e-6))


def test_dmt_is_registered_and_composes_with_vdw():
    assert "dmt" in NORMAL_LAWS and NORMAL_LAWS["dmt"].adhesive
    assert {"dmt", "dmt+vdw"} <= set(model_names())
    assert [law.name for law in ForceModel("dmt+vdw").nonbonded] == ["vdw"]
    assert ForceModel("dmt").nonbonded == ()


def test_dmt_force_is_hertz_less_a_constant_pull():
    fc = 4 * math.pi * GAMMA * R_STAR  # 2 pi w R*, w = 2 gamma
    assert float(pull_off_force_dmt(GAMMA, R_STAR)) == pytest.approx(fc, rel=1e-14)
    deltas = jnp.asarray([1e-14, 1e-10, 1e-8, 1e-7])
    f, a = elastic_normal_force(ForceModel("dmt"), deltas, _props())
    hertz = np.asarray(normal_force_hertz(deltas, R_STAR, E_STAR))
    np.testing.assert_allclose(np.asarray(f), hertz - fc, rtol=1e-12, atol=1e-12 * fc)
    np.testing.assert_allclose(np.asarray(a), np.sqrt(R_STAR * np.asarray(deltas)), rtol=1e-12)
    assert float(f[0]) == pytest.approx(-fc, rel=1e-9)  # the pull-off force, reached as delta -> 0+
    f_out, _ = elastic_normal_force(ForceModel("dmt"), jnp.asarray(-1e-9), _props())
    assert float(f_out) == 0.0  # broken at delta <= 0
    f0, _ = elastic_normal_force(ForceModel("dmt"), deltas, _props(gamma=0.0))
    np.testing.assert_allclose(np.asarray(f0), hertz, rtol=1e-12)


def test_dmt_energy_derivative_is_the_force_and_equilibrium_overlap():
    law = NORMAL_LAWS["dmt"]
    p = _props()
    dU = jax.grad(lambda d: law.energy(d, p))
    for d in [1e-10, 3e-9, 5e-8]:
        assert float(dU(d)) == pytest.approx(float(normal_force_dmt(d, R_STAR, E_STAR, GAMMA)), rel=1e-10)
    assert float(law.energy(-1e-9, p)) == 0.0
    d_eq = float(equilibrium_overlap_dmt(R_STAR, E_STAR, GAMMA))
    assert abs(float(normal_force_dmt(d_eq, R_STAR, E_STAR, GAMMA))) < 1e-9 * float(pull_off_force_dmt(GAMMA, R_STAR))


def test_dmt_coulomb_limit_takes_its_own_pull_off_force():
    """A pair sliding fast: |F_t| = mu |F_el + 2 F_c| with F_c = 4 pi gamma R* (JKR would give 3 pi gamma R*)."""
    delta = 2e-8
    geom = ContactGeometry(overlap=jnp.asarray([delta]), normal=jnp.asarray([[0.0, 0.0, 1.0]]),
                           arm_i=jnp.zeros((1, 3)), arm_j=jnp.zeros((1, 3)))
    v_rel = jnp.asarray([[5.0, 0.0, 0.0]])  # fast sliding: the spring saturates at once
    history = jnp.asarray([[1e-6, 0.0, 0.0]])
    pf = pair_force(ForceModel("dmt"), geom, v_rel, _props(), history, 1e-9)
    f_el = float(normal_force_dmt(delta, R_STAR, E_STAR, GAMMA))
    limit = 0.5 * abs(f_el + 2 * float(pull_off_force_dmt(GAMMA, R_STAR)))
    assert float(jnp.linalg.norm(pf.force_i[0, :2])) == pytest.approx(limit, rel=1e-9)


@pytest.mark.slow
def test_sphere_settles_on_plate_where_dmt_and_weight_balance():
    mat = Material(surface_energy=GAMMA)
    sim, params, s = build([[20e-6, 20e-6, R + 5e-9]], [[0, 0, 0]], model="dmt", material=mat,
                           dt=2e-9, gravity=(0, 0, -9.81), chunk_steps=5000)
    s = run_until(sim, params, s, 40000, chunk=5000)
    E = effective_youngs_modulus(mat.youngs_modulus, mat.poisson_ratio, mat.youngs_modulus, mat.poisson_ratio)
    weight = sphere_mass(R, mat.density) * 9.81
    expected = float(equilibrium_overlap_dmt(R, E, GAMMA, load=weight))  # against a plate R* = r
    assert abs(float(s.particles.velocity[0, 2])) < 1e-6
    assert R - float(s.particles.position[0, 2]) == pytest.approx(expected, rel=0.01)


@pytest.mark.slow
def test_a_case_file_with_the_dmt_model_runs(tmp_path):
    from jaxdem.host.runner import run_case
    case = load_case(SMALL_CASE + '[force_model]\nmodel = "dmt"\n', is_text=True)
    assert case["force_model"]["model"] == "dmt"
    run_case(case, str(tmp_path / "dmt"), make_figures=False)
    run = load_run(str(tmp_path / "dmt"))
    assert 'model = "dmt"' in run.case_toml
    assert run.summary["steps"] > 0 and run.summary["contacts"] > 0  # the adhesive spheres stuck together
    assert run.summary["max_overlap_ratio"] < 0.1
