"""jax.grad through a short simulation (chunks under jax.checkpoint) against finite differences."""
import jax
import jax.numpy as jnp
import pytest

from helpers import head_on_pair
from jaxdem.device._pytree import replace
from jaxdem.device.materials import Material
from jaxdem.device.step import rollout

BASE = {"surface_energy": 0.0005, "restitution": 0.5, "youngs_modulus": 5e6}


FIELDS = sorted(BASE)
pytestmark = pytest.mark.xdist_group("rebound_gradient")  # one worker compiles the gradient for all three fields


@pytest.fixture(scope="module")
def rebound():
    """(x0, speed, d speed / dx at x0): the rebound speed [m/s] of a head-on JKR pair as a function of
    the material values x = (BASE[f] for f in FIELDS), jitted once, and its gradient by one reverse pass."""
    mat = Material(**BASE)
    sim, params, s = head_on_pair(0.3, model="jkr", material=mat, dt=2e-9)

    def speed(x):
        values = {f: jnp.reshape(x[k], (1,)) for k, f in enumerate(FIELDS)}
        out = rollout(sim.step, s, replace(params, material=replace(params.material, **values)), 10, 200)
        v = out.particles.velocity
        return v[1, 0] - v[0, 0]

    x0 = jnp.asarray([BASE[f] for f in FIELDS])
    return x0, jax.jit(speed), jax.jit(jax.grad(speed))(x0)


@pytest.mark.parametrize("field", FIELDS)
def test_gradient_of_rebound_speed_matches_finite_differences(rebound, field):
    x0, f, grad = rebound
    k = FIELDS.index(field)
    h = jnp.zeros(len(FIELDS)).at[k].set(1e-4 * x0[k])
    fd = float((f(x0 + h) - f(x0 - h)) / (2 * h[k]))
    assert float(grad[k]) == pytest.approx(fd, rel=2e-3)
    assert float(f(x0)) > 0  # it did rebound
