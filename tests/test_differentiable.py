"""jax.grad through a short simulation (chunks under jax.checkpoint) against finite differences."""
import jax
import jax.numpy as jnp
import pytest

from helpers import head_on_pair
from jaxdem.device._pytree import replace
from jaxdem.device.materials import Material
from jaxdem.device.step import rollout

BASE = {"surface_energy": 0.0005, "restitution": 0.5, "youngs_modulus": 5e6}


@pytest.fixture(scope="module")
def rebound():
    mat = Material(**BASE)
    sim, params, s = head_on_pair(0.3, model="jkr", material=mat, dt=2e-9)

    def with_(field, value):
        return replace(params, material=replace(params.material, **{field: jnp.reshape(value, (1,))}))

    def speed(field, value):
        out = rollout(sim.step, s, with_(field, value), 10, 200)
        v = out.particles.velocity
        return v[1, 0] - v[0, 0]  # rebound speed [m/s]

    return speed


@pytest.mark.parametrize("field", sorted(BASE))
def test_gradient_of_rebound_speed_matches_finite_differences(rebound, field):
    x0 = BASE[field]
    grad = float(jax.jit(jax.grad(lambda x: rebound(field, x)))(jnp.asarray(x0)))
    f = jax.jit(lambda x: rebound(field, x))
    h = 1e-4 * x0
    fd = float((f(x0 + h) - f(x0 - h)) / (2 * h))
    assert grad == pytest.approx(fd, rel=2e-3)
    assert float(f(x0)) > 0  # it did rebound
