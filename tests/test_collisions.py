"""Two-body and one-body dynamics against what physics says."""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from helpers import R, build, head_on_pair, kinetic_energy, run_until
from jaxdem.device.materials import Material, effective_youngs_modulus, sphere_mass


def _separated(state):
    x = np.asarray(state.particles.position)
    return np.linalg.norm(x[1] - x[0]) > 2 * R + 1e-8


def test_jkr_collision_without_damping_conserves_energy():
    mat = Material(restitution=1.0, surface_energy=0.004)
    sim, params, s = head_on_pair(0.2, model="jkr", material=mat, dt=1e-9, chunk_steps=500)
    ke0 = kinetic_energy(s)
    s = run_until(sim, params, s, 6000)
    assert _separated(s)
    assert kinetic_energy(s) == pytest.approx(ke0, rel=0.01)


@pytest.mark.parametrize("speed", [0.05, 0.5, 2.0])
def test_restitution_equals_input_without_adhesion(speed):
    mat = Material(restitution=0.3, surface_energy=0.0)
    sim, params, s = head_on_pair(speed, model="jkr", material=mat, dt=1e-9, chunk_steps=500)
    n = int(3.0e-6 / speed * 1e-0 / 1e-9) + 2000 if speed < 0.1 else 4000
    s = run_until(sim, params, s, n)
    assert _separated(s)
    v = np.asarray(s.particles.velocity)
    e = (v[1, 0] - v[0, 0]) / speed
    assert e == pytest.approx(0.3, abs=0.01)


def _settled_overlap_reference(mat, r, g_acc):
    """delta where F_JKR(delta) = F_vdW + m g for a sphere on a plate (R* = r, m* = m)."""
    E = effective_youngs_modulus(mat.youngs_modulus, mat.poisson_ratio, mat.youngs_modulus, mat.poisson_ratio)
    g = mat.surface_energy
    load = 4 * math.pi * g * r + sphere_mass(r, mat.density) * g_acc  # A_H R/(6 D^2) = 4 pi gamma R
    c = math.sqrt(math.pi * g / E)
    fa = lambda a: 4 * E * a**3 / (3 * r) - 4 * c * E * a**1.5 - load  # noqa: E731
    a0 = (4 * math.pi * g * r * r / E) ** (1 / 3)
    a = brentq(fa, a0, 100 * a0, xtol=1e-30, rtol=1e-14)
    return a * a / r - 2 * c * math.sqrt(a)


def test_sphere_settles_on_plate_where_jkr_vdw_and_weight_balance():
    mat = Material(surface_energy=0.004)
    sim, params, s = build([[20e-6, 20e-6, R + 5e-9]], [[0, 0, 0]], model="jkr+vdw", material=mat,
                           dt=2e-9, gravity=(0, 0, -9.81), chunk_steps=5000)
    s = run_until(sim, params, s, 40000, chunk=5000)
    overlap = R - float(s.particles.position[0, 2])
    assert abs(float(s.particles.velocity[0, 2])) < 1e-6
    assert overlap == pytest.approx(_settled_overlap_reference(mat, R, 9.81), rel=0.01)


def test_pair_across_periodic_boundary_feels_the_same_force():
    gap = -1e-8  # overlapping
    inside = [[20e-6 - R, 20e-6, 20e-6], [20e-6 + R + gap, 20e-6, 20e-6]]
    x0 = 40e-6 - 1e-7  # i near the right edge, j to its right through the boundary
    across = [[x0, 20e-6, 20e-6], [x0 + 2 * R + gap - 40e-6, 20e-6, 20e-6]]
    vel = [[0.01, 0.003, 0], [-0.01, 0, 0.002]]
    f = []
    for pos in (inside, across):
        _, _, s = build(pos, vel, model="jkr+vdw", material=Material(surface_energy=0.004))
        f.append(np.asarray(s.particles.force))
    assert np.abs(f[0]).max() > 1e-9
    np.testing.assert_allclose(f[1], f[0], rtol=1e-9, atol=1e-12 * np.abs(f[0]).max())


def test_sliding_sphere_ends_rolling_at_five_sevenths():
    mat = Material(surface_energy=0.0, friction=0.5)
    v0 = 2e-3
    z0 = R - 2.7e-11  # about the static Hertz overlap under its own weight
    sim, params, s = build([[5e-6, 20e-6, z0]], [[v0, 0, 0]], model="hertz", material=mat, dt=2e-8,
                           gravity=(0, 0, -9.81), chunk_steps=5000)
    t_slip = 2 * v0 / (7 * 0.5 * 9.81)
    s = run_until(sim, params, s, int(3 * t_slip / 2e-8), chunk=5000)
    vx = float(s.particles.velocity[0, 0])
    wy = float(s.particles.angular_velocity[0, 1])
    assert vx == pytest.approx(5 / 7 * v0, rel=0.01)
    assert wy * R == pytest.approx(vx, rel=0.01)  # rolling without slip


@pytest.mark.parametrize("theta_deg", [20.0, 70.0])
def test_sphere_on_tilted_plate_rolls_or_slips(theta_deg):
    mu = 0.5
    th = math.radians(theta_deg)
    g = 9.81
    grav = (g * math.sin(th), 0.0, -g * math.cos(th))  # tilting gravity = tilting the plate
    sim, params, s = build([[5e-6, 20e-6, R - 2e-11]], [[0, 0, 0]], model="hertz",
                           material=Material(surface_energy=0.0, friction=mu), dt=2e-8, gravity=grav,
                           chunk_steps=500)
    s = run_until(sim, params, s, 2000)
    t1, v1 = 2000 * 2e-8, float(s.particles.velocity[0, 0])
    s = run_until(sim, params, s, 20000, chunk=5000)
    t2, v2 = 22000 * 2e-8, float(s.particles.velocity[0, 0])
    acc = (v2 - v1) / (t2 - t1)
    rolls = math.tan(th) < 3.5 * mu
    expected = 5 / 7 * g * math.sin(th) if rolls else g * (math.sin(th) - mu * math.cos(th))
    assert acc == pytest.approx(expected, rel=0.01)
    slip = v2 - float(s.particles.angular_velocity[0, 1]) * R
    if rolls:
        assert abs(slip) < 1e-3 * v2
    else:
        assert slip > 0.1 * v2
