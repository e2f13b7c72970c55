"""Rolling resistance (jaxdem/device/contact/rolling/): the constant directional torque against closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem.device._pytree import replace
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.contact.registry import ROLLING_LAWS, rolling_names
from jaxdem.device.domain import Domain
from jaxdem.device.engine import make_engine
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material, rayleigh_time
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.state import kinetic_energy
from jaxdem.host.config import ConfigError, load_case

from helpers import R, SMALL_CASE


def test_the_law_is_registered_bounded_dissipative_and_silent_at_rest():
    assert rolling_names() == ["none", "constant_torque"]
    law = ROLLING_LAWS["constant_torque"].torque
    rng = np.random.default_rng(0)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    omega = rng.normal(0, 1e4, (200, 3))
    r_eff, load, mu_r = rng.uniform(0.5e-6, 2e-6, 200), rng.uniform(0, 1e-7, 200), rng.uniform(0, 0.3, 200)
    inv_i = np.full(200, 1.0 / 1e-24)
    for dt in (0.0, 1e-8):
        m = np.asarray(law(jnp.asarray(omega), jnp.asarray(n), r_eff, load, mu_r, inv_i, dt, np.ones(200, bool)))
        assert np.all(np.linalg.norm(m, axis=1) <= mu_r * r_eff * load * (1 + 1e-12))  # |M| <= mu_r R* F_N
        assert np.all(np.einsum("ij,ij->i", m, omega) <= 0)  # it only takes energy
        assert np.all(np.abs(np.einsum("ij,ij->i", m, n)) <= 1e-12 * np.linalg.norm(m, axis=1))  # in the tangent plane
    m = law(jnp.zeros((200, 3)), jnp.asarray(n), r_eff, load, mu_r, inv_i, 1e-8, np.ones(200, bool))
    assert np.all(np.asarray(m) == 0.0)  # no relative rotation: no torque
    twist = jnp.asarray(n) * 5e3  # a spin about the normal alone
    assert np.allclose(np.asarray(law(twist, jnp.asarray(n), r_eff, load, mu_r, inv_i, 1e-8, np.ones(200, bool))), 0.0)
    off = law(jnp.asarray(omega), jnp.asarray(n), r_eff, load, mu_r, inv_i, 1e-8, np.zeros(200, bool))
    assert np.all(np.asarray(off) == 0.0)  # out of contact


@pytest.mark.slow
def test_a_sphere_sliding_onto_the_floor_rolls_and_stops_where_the_laws_predict():
    """A Hertz sphere resting on the floor is given a speed v0 and no spin: it slides (Coulomb friction mu
    decelerates it and spins it up against the rolling torque), rolls once v = omega R, then the rolling
    torque mu_r R m g decelerates it at (5/7) mu_r g to rest. Closed form: during the slide v = v0 - mu g t
    and omega R = (5/2)(mu - mu_r) g t, equal at t1 = v0 / (g (mu + 5/2 (mu - mu_r))); then it rolls
    v1^2 / (2 (5/7) mu_r g). Its kinetic energy only falls, and at rest it stays at rest."""
    mu, mu_r, g, v0 = 0.5, 0.1, 1e5, 0.1  # a strong gravity: the roll is over in ~10 us
    m = Material(restitution=0.3, friction=mu, rolling_friction=mu_r)
    domain = Domain(lx=400 * R, ly=40 * R, z_bottom=0.0, z_top=40 * R)
    eng = make_engine(domain, ForceModel("hertz", rolling="constant_torque"), max_radius=R, d_max=m.d_max,
                      skin=0.3 * R, all_pairs=True)
    dt = 0.2 * rayleigh_time(R, m.density, m.youngs_modulus, m.poisson_ratio)
    prm = make_params(m, dt=dt, gravity=(0.0, 0.0, -g))
    s = eng.initial_state(make_spheres(np.array([[20 * R, 20 * R, R]]), R, m.density), prm, chunk_steps=3000)
    s = eng.advance(s, prm, 3000)  # settled on the floor
    assert float(jnp.abs(s.particles.velocity).max()) < 1e-6 * v0
    s = replace(s, particles=replace(s.particles, velocity=s.particles.velocity.at[0, 0].set(v0)))
    x0 = float(s.particles.position[0, 0])
    energies = [float(kinetic_energy(s.particles))]
    for _ in range(20):
        s = eng.advance(s, prm, 50)
        energies.append(float(kinetic_energy(s.particles)))
    t1 = v0 / (g * (mu + 2.5 * (mu - mu_r)))
    v1 = v0 - mu * g * t1
    predicted = v0 * t1 - 0.5 * mu * g * t1 ** 2 + v1 ** 2 / (2 * 5 / 7 * mu_r * g)
    travelled = float(s.particles.position[0, 0]) - x0
    assert travelled == pytest.approx(predicted, rel=0.03)
    assert float(jnp.abs(s.particles.velocity[0, 0])) < 1e-3 * v0  # at rest
    assert float(jnp.abs(s.particles.angular_velocity).max()) * R < 1e-3 * v0
    assert np.all(np.diff(energies) <= 1e-9 * energies[0])  # dissipated only
    rest = float(s.particles.position[0, 0])
    s = eng.advance(s, prm, 500)
    assert float(s.particles.position[0, 0]) == pytest.approx(rest, abs=1e-4 * R)  # and stays there


def test_rolling_resistance_from_a_case_and_off_by_default():
    case = load_case(SMALL_CASE, is_text=True)
    assert case["force_model"]["rolling"] == "none" and case["material"]["rolling_friction"] == 0.0
    rolled = load_case(SMALL_CASE.replace("[material]\n", "[material]\nrolling_friction = 0.2\n")
                       + '[force_model]\nrolling = "constant_torque"\n', is_text=True)
    assert rolled["force_model"]["rolling"] == "constant_torque" and rolled["material"]["rolling_friction"] == 0.2
    with pytest.raises(ConfigError, match=r"\[force_model\] rolling = 'epsd' is not allowed: must be one of"):
        load_case(SMALL_CASE + '[force_model]\nrolling = "epsd"\n', is_text=True)
    with pytest.raises(ConfigError, match=r"\[material\] rolling_friction = -0.1 is not allowed"):
        load_case(SMALL_CASE.replace("[material]\n", "[material]\nrolling_friction = -0.1\n"), is_text=True)
