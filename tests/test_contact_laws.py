"""The force laws against their analytic forms (paper Eqs. 6-9, docs/physics.md)."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import jaxdem  # noqa: F401
from jaxdem.device.contact.nonbonded.vdw import energy_vdw, force_vdw, hamaker_constant
from jaxdem.device.contact.normal.hertz import normal_force_hertz
from jaxdem.device.contact.normal.jkr import contact_radius_jkr, normal_force_jkr
from jaxdem.device.materials import effective_youngs_modulus

E_STAR = effective_youngs_modulus(5e6, 0.3, 5e6, 0.3)
R_STAR = 0.91e-6


def _a_reference(delta, R, E, g):
    """Largest root of delta = a^2/R - 2 sqrt(pi g a / E) by bracketing (independent of the closed form)."""
    f = lambda a: a * a / R - 2 * math.sqrt(math.pi * g * a / E) - delta  # noqa: E731
    a0 = (4 * math.pi * g * R * R / E) ** (1 / 3)
    hi = max(2 * a0, 2 * math.sqrt(R * max(delta, 0)) + 2 * a0 + 1e-12)
    return brentq(f, a0 * (1 - 1e-12) if g > 0 else 0.0, hi, xtol=1e-30, rtol=1e-14)


@settings(max_examples=200, deadline=None)
@given(log_delta=st.floats(-12, -6.5), log_g=st.floats(-5, -1), log_E=st.floats(6, 10))
def test_contact_radius_matches_root_of_jkr_relation(log_delta, log_g, log_E):
    delta, g, E = 10**log_delta, 10**log_g, 10**log_E
    a = float(contact_radius_jkr(delta, R_STAR, E, g))
    assert a == pytest.approx(_a_reference(delta, R_STAR, E, g), rel=1e-9)


def test_contact_radius_at_zero_overlap_and_hertz_limit():
    g = 0.004
    a0 = float(contact_radius_jkr(0.0, R_STAR, E_STAR, g))
    assert a0 == pytest.approx((4 * math.pi * g * R_STAR**2 / E_STAR) ** (1 / 3), rel=1e-12)
    for d in [1e-10, 1e-8, 1e-7]:
        assert float(contact_radius_jkr(d, R_STAR, E_STAR, 0.0)) == pytest.approx(math.sqrt(R_STAR * d), rel=1e-12)
        assert float(normal_force_jkr(d, R_STAR, E_STAR, 0.0)) == pytest.approx(
            float(normal_force_hertz(d, R_STAR, E_STAR)), rel=1e-12)


def test_largest_jkr_attraction_is_eight_ninths_of_pull_off_at_zero_overlap():
    g = 0.004
    fc = 3 * math.pi * g * R_STAR
    deltas = np.concatenate([[1e-16], np.geomspace(1e-14, 1e-6, 4000)])
    f = np.asarray(normal_force_jkr(jnp.asarray(deltas), R_STAR, E_STAR, g))
    assert f[0] == pytest.approx(-8 / 9 * fc, rel=1e-6)
    assert f.min() == pytest.approx(-8 / 9 * fc, rel=1e-6)  # most attractive at delta -> 0+
    assert np.all(np.diff(f) > 0)  # monotone: the law's own minimum -3 pi g R* is not on this branch
    assert float(normal_force_jkr(-1e-9, R_STAR, E_STAR, g)) == 0.0  # broken at delta <= 0


def test_vdw_force_and_energy():
    g, dmin, dmax = 0.004, 1.65e-10, 1e-6
    A = float(hamaker_constant(g, dmin))
    assert A == pytest.approx(24 * math.pi * dmin**2 * g)
    assert float(force_vdw(1e-9, R_STAR, g, dmin, dmax)) == pytest.approx(A * R_STAR / (6 * dmin**2), rel=1e-12)
    assert float(force_vdw(0.0, R_STAR, g, dmin, dmax)) == pytest.approx(4 * math.pi * g * R_STAR, rel=1e-12)
    d = -3e-8
    assert float(force_vdw(d, R_STAR, g, dmin, dmax)) == pytest.approx(A * R_STAR / (6 * (d - dmin) ** 2), rel=1e-12)
    assert float(force_vdw(-1.01e-6, R_STAR, g, dmin, dmax)) == 0.0
    # F_rep = dU/d delta = -F_vdW, by autodiff
    dU = jax.grad(lambda x: energy_vdw(x, R_STAR, g, dmin, dmax))
    for x in [-9e-7, -1e-8, -1e-10, 1e-9, 5e-8]:
        assert float(dU(x)) == pytest.approx(-float(force_vdw(x, R_STAR, g, dmin, dmax)), rel=1e-10)
    assert float(energy_vdw(-dmax, R_STAR, g, dmin, dmax)) == pytest.approx(0.0, abs=1e-30)


def test_contact_radius_gradients_are_finite_at_gamma_zero():
    grad = jax.grad(lambda E: normal_force_jkr(1e-8, R_STAR, E, 0.0))(E_STAR)
    assert np.isfinite(float(grad))
    grad_g = jax.grad(lambda g: normal_force_jkr(1e-8, R_STAR, E_STAR, g))(0.004)
    fd = (float(normal_force_jkr(1e-8, R_STAR, E_STAR, 0.004 * (1 + 1e-6)))
          - float(normal_force_jkr(1e-8, R_STAR, E_STAR, 0.004 * (1 - 1e-6)))) / (0.008e-6)
    assert float(grad_g) == pytest.approx(fd, rel=1e-5)
