"""[run] precision = "mixed": the contact laws in float32, in each pair's own units, and the superquadric midway
solve in float32, against "double" (float64, SI units). Tolerances of docs/physics.md: restitution 1e-4
(relative), the JKR forces and pull-off 1e-5, the energy of an elastic collision 1e-5, the tangential spring of
an oblique impact 1e-4, the cube overlap 0.5 %."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import R, build, build_superquadrics, head_on_pair, kinetic_energy, run_until
from jaxdem.device.contact.force_model import ForceModel, PairProperties, pair_force
from jaxdem.device.contact.geometry import ContactGeometry
from jaxdem.device.materials import Material


def _props(n, gamma=0.004):
    c = lambda v: jnp.full(n, v)  # noqa: E731
    m = Material(surface_energy=gamma)
    E = 1.0 / (2 * (1 - m.poisson_ratio**2) / m.youngs_modulus)
    G = 1.0 / (2 * 2 * (2 - m.poisson_ratio) * (1 + m.poisson_ratio) / m.youngs_modulus)
    return PairProperties(r_eff=c(0.5 * 1.82e-6), m_eff=c(0.5 * 2730 * 4 / 3 * math.pi * 1.82e-6**3), E_eff=c(E),
                          G_eff=c(G), gamma=c(gamma), restitution=c(0.3), friction=c(0.5), d_min=c(1.65e-10),
                          d_max=c(1e-6), rolling_friction=c(0.0))


def test_the_mixed_laws_give_the_double_forces_over_the_contact_and_the_van_der_waals_range():
    """F_n, the load of the Coulomb limit and the tangential force of JKR + vdW from -D_max to a deep
    overlap (and at the pull-off point delta -> 0+, F = -(8/9) 3 pi gamma R* + vdW) within 1e-5 of the
    largest force's scale; the spring within 1e-5 of its own."""
    delta = np.concatenate([-np.geomspace(1e-6, 1e-12, 40), np.geomspace(1e-13, 5e-8, 60)])
    n = len(delta)
    rng = np.random.default_rng(0)
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    geom = ContactGeometry(overlap=jnp.asarray(delta), normal=jnp.asarray(normal), arm_i=jnp.zeros((n, 3)),
                           arm_j=jnp.zeros((n, 3)))
    v = jnp.asarray(rng.normal(size=(n, 3)) * 0.05)
    xi = jnp.asarray(rng.normal(size=(n, 3)) * 1e-10)
    out = {}
    for precision in ("double", "mixed"):
        out[precision] = pair_force(ForceModel("jkr+vdw", precision=precision), geom, v, _props(n), xi, 1e-9)
        assert out[precision].force_i.dtype == jnp.float64
    d, m = out["double"], out["mixed"]
    scale = float(jnp.max(jnp.abs(d.normal_force)))
    assert float(jnp.max(jnp.abs(m.normal_force - d.normal_force))) < 1e-5 * scale
    assert float(jnp.max(jnp.abs(m.load - d.load))) < 1e-5 * float(jnp.max(d.load))
    assert float(jnp.max(jnp.abs(m.force_i - d.force_i))) < 1e-5 * scale
    assert float(jnp.max(jnp.abs(m.history - d.history))) < 1e-5 * float(jnp.max(jnp.abs(d.history)))
    np.testing.assert_array_equal(np.asarray(m.in_contact), np.asarray(d.in_contact))
    first = int(np.argmax(delta > 0))  # the shallowest contact (1e-13 m): the JKR pull-off force (8/9) F_c and the
    r = float(_props(1).r_eff[0])  # vdW at contact, A_H R* / (6 D_min^2) = 4 pi gamma R*
    pull_off = -8 / 9 * 3 * math.pi * 0.004 * r - 4 * math.pi * 0.004 * r
    assert float(d.normal_force[first]) == pytest.approx(pull_off, rel=1e-3)  # (delta is not quite 0)
    assert float(m.normal_force[first]) == pytest.approx(float(d.normal_force[first]), rel=1e-5)


def _restitutions(pair, steps):
    """{precision: restitution} of a head-on pair approaching at 0.5 m/s along x (``pair(precision)``)."""
    e = {}
    for precision in ("double", "mixed"):
        sim, params, s = pair(precision)
        s = run_until(sim, params, s, steps, chunk=steps)
        v = np.asarray(s.particles.velocity)
        e[precision] = (v[1, 0] - v[0, 0]) / 0.5
    assert e["double"] > 0.1  # it rebounded
    return e


@pytest.mark.parametrize("model, gamma", [("jkr+vdw", 0.0005), ("hertz", 0.0)])
def test_a_sphere_pairs_restitution_is_the_doubles_within_1e_4(model, gamma):
    e = _restitutions(lambda precision: head_on_pair(0.5, model=model, material=Material(
        restitution=0.3, surface_energy=gamma), dt=1e-9, precision=precision, chunk_steps=3000), 3000)
    assert abs(e["mixed"] / e["double"] - 1) < 1e-4, e


def test_an_elastic_collision_keeps_its_energy_to_1e_5_in_mixed_precision():
    sim, params, s = head_on_pair(0.5, model="hertz", material=Material(restitution=1.0), dt=1e-9, precision="mixed",
                                  chunk_steps=3000)
    ke0 = kinetic_energy(s)
    s = run_until(sim, params, s, 3000, chunk=3000)
    assert int(s.contacts) == 0
    assert abs(kinetic_energy(s) / ke0 - 1) < 1e-5


@pytest.mark.parametrize("skin", [None, 0.01])
def test_an_oblique_impact_spins_the_pair_as_in_double_precision(skin):
    """The tangential spring over the contact's life: the spin and the sliding velocity after an oblique
    impact (friction and its history) within 1e-4 of double precision; with a skin of 0.01 R (a cell list
    rebuilt every few tens of steps) the spring is carried across the rebuilds during the contact."""
    out = {}
    runs = [("double", None), ("mixed", skin)] + ([("double", skin)] if skin else [])  # (+ double across rebuilds)
    for precision, run_skin in runs:
        pos = [[20e-6 - R - 1e-8, 20e-6, 20e-6], [20e-6 + R + 1e-8, 20e-6 + 0.8 * R, 20e-6]]
        lists = {} if run_skin is None else dict(skin=run_skin * R, all_pairs=False)
        chunk = 4000 if run_skin is None else 250
        sim, params, s = build(pos, [[0.25, 0.0, 0.0], [-0.25, 0.0, 0.0]], model="jkr",
                               material=Material(surface_energy=0.001), dt=1e-9, precision=precision,
                               chunk_steps=chunk, **lists)
        rebuilt_in_contact = 0
        for _ in range(4000 // chunk):
            builds, touching = int(s.neighbors.n_builds), int(s.contacts) > 0
            s = run_until(sim, params, s, chunk, chunk=chunk)
            rebuilt_in_contact += (int(s.neighbors.n_builds) - builds) if touching and int(s.contacts) > 0 else 0
        assert run_skin is None or rebuilt_in_contact >= 3, rebuilt_in_contact  # measured 6
        out[precision, run_skin] = (np.asarray(s.particles.angular_velocity), np.asarray(s.particles.velocity))
    (w_d, v_d), (w_m, v_m) = out["double", None], out["mixed", skin]
    if skin:  # the spring carried across the rebuilds: the spin of the run without them, to round-off
        np.testing.assert_allclose(out["double", skin][0], w_d, rtol=0, atol=1e-9 * np.abs(w_d).max())
    assert np.abs(w_d).max() * R > 1e-3  # it spun
    assert np.abs(w_m - w_d).max() < 1e-4 * np.abs(w_d).max()
    assert np.abs(v_m - v_d).max() < 1e-4 * np.abs(v_d).max()


def test_a_cube_pairs_restitution_is_the_doubles_within_1e_4():
    """Two of the paper's cubes face to face (the midway solve and the laws in float32)."""
    a = 1.5e-6
    e = _restitutions(lambda precision: build_superquadrics(
        [[20e-6 - a - 1e-8, 20e-6, 20e-6], [20e-6 + a + 1e-8, 20e-6, 20e-6]], [a, a, a, 8, 8],
        velocities=[[0.25, 0, 0], [-0.25, 0, 0]], model="jkr", material=Material(restitution=0.3, surface_energy=0.0002),
        dt=2e-9, shape_exponent=8, precision=precision, chunk_steps=2000), 2000)
    assert abs(e["mixed"] / e["double"] - 1) < 1e-4, e


@pytest.mark.parametrize("exponent", [8, None])
def test_the_cube_overlap_of_the_float32_midway_solve_is_the_doubles_within_half_a_percent(exponent):
    """Random touching pairs of the paper's cubes (random orientations, centre distance 1.9 a to the bounding
    spheres' reach), each solved cold in both precisions, on the integer-power path and the general one."""
    from jaxdem.device.shapes import superquadric as sq
    rng = np.random.default_rng(3)
    a, n_pairs = 1.5e-6, 1000
    bound = float(sq.bounding_radius(a, a, a, 8.0, 8.0))
    q = rng.normal(size=(2, n_pairs, 4))
    q = jnp.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True))
    u = rng.normal(size=(n_pairs, 3))
    d = jnp.asarray(u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1.9 * a, 2 * bound, (n_pairs, 1)))
    shape, b = jnp.tile(jnp.array([a, a, a, 8.0, 8.0]), (n_pairs, 1)), jnp.full(n_pairs, bound)
    solve = jax.jit(lambda precision: sq.superquadric_pair(d, q[0], shape, b, q[1], shape, b, 0.0,
                                                            jnp.zeros((n_pairs, sq.MIDWAY_STATE)), exponent=exponent,
                                                            precision=precision), static_argnums=0)
    out = {precision: solve(precision) for precision in ("double", "mixed")}
    (g64, _, ok64, _), (g32, _, ok32, _) = out["double"], out["mixed"]
    np.testing.assert_array_equal(ok32, ok64)
    touching = np.asarray(ok64 & (g64.overlap > 0))
    assert touching.sum() > 400
    o64, o32 = np.asarray(g64.overlap)[touching], np.asarray(g32.overlap)[touching]
    assert o64.min() < 1e-3 * bound  # grazing contacts among them
    assert np.all(np.abs(o32 - o64) <= 5e-3 * o64), np.max(np.abs(o32 / o64 - 1))
    cos = np.sum(np.asarray(g32.normal)[touching] * np.asarray(g64.normal)[touching], axis=1)
    assert np.all(cos > 1 - 1e-6)


def test_a_resumed_run_may_not_change_its_precision():
    from helpers import SMALL_CASE
    from jaxdem.host.config import ConfigError, check_resume, load_case
    double = load_case(SMALL_CASE, is_text=True)
    mixed = load_case(SMALL_CASE, is_text=True, overrides=["run.precision=mixed"])
    with pytest.raises(ConfigError, match=r'\[run\] precision = "double" there, "mixed" now'):
        check_resume(double, mixed, "checkpoint.h5")
    with pytest.raises(ConfigError, match=r"\[run\] precision = 'single' is not allowed"):
        load_case(SMALL_CASE, is_text=True, overrides=["run.precision=single"])
