"""jax.grad through a short simulation (chunks under jax.checkpoint) against finite differences.

The program is the README's ``jax.grad`` example, run as written: the rebound speed of a head-on JKR pair
after 2 000 steps as a function of its surface energy, restitution and Young's modulus.
"""
import pytest

from helpers import readme_gradient_block

pytestmark = pytest.mark.xdist_group("rebound_gradient")  # one worker compiles the gradient for all three fields


@pytest.fixture(scope="module")
def rebound():
    """(values, speed, d speed / d values): the README block executed (its print included), its jitted
    rebound speed [m/s], and the gradient by one reverse pass."""
    namespace = {}
    exec(compile(readme_gradient_block(), "README.md (jax.grad example)", "exec"), namespace)
    values = namespace["values"]
    return values, namespace["speed"], namespace["gradient"](values)


@pytest.mark.parametrize("field", ["surface_energy", "restitution", "youngs_modulus"])
def test_gradient_of_rebound_speed_matches_finite_differences(rebound, field):
    values, f, grad = rebound
    h = 1e-4 * values[field]
    up, down = dict(values), dict(values)
    up[field], down[field] = values[field] + h, values[field] - h
    fd = float((f(up) - f(down)) / (2 * h))
    assert float(grad[field]) == pytest.approx(fd, rel=2e-3)
    assert float(f(values)) > 0  # it did rebound
