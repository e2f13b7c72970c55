"""Insertion: no overlap by the true shape (across periodic boundaries too), Eq. 15, stream mass flow."""
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401
from jaxdem.host.config import ConfigError
from jaxdem.device.shapes.superquadric import MIDWAY_STATE, superquadric_pair
from jaxdem.device.domain import Domain
from jaxdem.host.insertion import Body, InsertionError, StreamInsertion, initial_velocities, place_particles
from jaxdem.device.shapes.superquadric import bounding_radius, superquadric_volume
from jaxdem.device.shapes.sphere import make_spheres

CUBE = (1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0)
R_B = float(bounding_radius(*CUBE))


def min_image(d, dom):
    d = d.copy()
    d[..., 0] -= dom.lx * np.round(d[..., 0] / dom.lx)
    d[..., 1] -= dom.ly * np.round(d[..., 1] / dom.ly)
    return d


def all_pairs(n):
    i, j = np.triu_indices(n, 1)
    return i, j


def test_cubes_at_packing_fraction_0p2_do_not_overlap_by_true_shape_across_periodic_boundaries():
    dom = Domain(lx=14e-6, ly=14e-6, z_bottom=0.0, z_top=80e-6)
    vol = float(superquadric_volume(*CUBE))
    n = int(0.2 * dom.lx * dom.ly * dom.height / vol)  # the paper's initial packing (Fig. 6)
    x, q = place_particles(dom, n, Body(R_B, CUBE[:3]), 0.0, dom.z_top, np.random.default_rng(3))
    assert x.shape == (n, 3) and n > 100
    assert np.all(x[:, 2] - R_B >= -1e-15) and np.all(x[:, 2] + R_B <= dom.z_top + 1e-15)
    i, j = all_pairs(n)
    d = min_image(x[j] - x[i], dom)
    close = np.linalg.norm(d, axis=1) < 2 * R_B
    wraps = np.any(np.abs(x[j] - x[i])[:, :2] > np.array([dom.lx, dom.ly]) / 2, axis=1)
    assert np.sum(close & wraps) > 10  # the periodic images are really tested
    assert np.sum(close) > 0.5 * n  # bounding spheres overlap often at 0.2: the true shape decides
    ii, jj = i[close], j[close]
    shape = jnp.broadcast_to(jnp.asarray(CUBE), (len(ii), 5))
    rb = jnp.full(len(ii), R_B)
    geom, _, conv, _ = superquadric_pair(jnp.asarray(d[close]), jnp.asarray(q[ii]), shape, rb, jnp.asarray(q[jj]),
                                         shape, rb, 0.0, jnp.zeros((len(ii), MIDWAY_STATE)))
    overlap = np.asarray(geom.overlap)
    assert np.all(np.asarray(conv))
    assert np.all(overlap < 0.0), overlap.max()


def test_spheres_do_not_overlap_across_periodic_boundaries_and_respect_the_region():
    dom = Domain(lx=12e-6, ly=12e-6, z_bottom=0.0, z_top=60e-6)
    r = 1.82e-6
    x, q = place_particles(dom, 60, Body(r), 10e-6, 50e-6, np.random.default_rng(0))
    i, j = all_pairs(len(x))
    dist = np.linalg.norm(min_image(x[j] - x[i], dom), axis=1)
    assert dist.min() >= 2 * r * (1 - 1e-12)
    assert x[:, 2].min() >= 10e-6 + r and x[:, 2].max() <= 50e-6 - r
    np.testing.assert_array_equal(q, np.tile([1.0, 0, 0, 0], (60, 1)))
    for body in (Body(r), Body(2.26e-6, (1.5e-6, 1.5e-6, 1.5e-6))):  # none to place: empty arrays, not an error
        x0, q0 = place_particles(dom, 0, body, 10e-6, 50e-6, np.random.default_rng(0), existing=x)
        assert x0.shape == (0, 3) and q0.shape == (0, 4)


def test_impossible_insertion_says_how_many_and_where():
    dom = Domain(lx=12e-6, ly=12e-6, z_bottom=0.0, z_top=60e-6)
    with pytest.raises(InsertionError, match=r"could place only \d+ of 400 particles in z in \[0, 2e-05\]"):
        place_particles(dom, 400, Body(1.82e-6), 0.0, 20e-6, np.random.default_rng(0), max_attempts_factor=20)


def test_initial_velocities_follow_eq15():
    v_ad, v_vf, n = 0.5, 0.25, 200000
    v = initial_velocities(n, v_ad, v_vf, np.random.default_rng(1))
    assert np.all(v[:, :2] == 0.0)
    vz = v[:, 2]
    assert vz.min() >= -v_ad - v_vf and vz.max() <= -v_ad + v_vf
    assert vz.min() < -v_ad - 0.99 * v_vf and vz.max() > -v_ad + 0.99 * v_vf  # the whole range is used
    sem = v_vf / np.sqrt(3 * n)
    assert abs(vz.mean() + v_ad) < 4 * sem
    assert np.var(vz) == pytest.approx(v_vf**2 / 3, rel=0.01)  # uniform on [-1, 1] x v_vf


def test_stream_batches_avoid_the_particles_already_in_the_factory_and_keep_the_mass_flow():
    dom = Domain(lx=20e-6, ly=20e-6, z_bottom=0.0, z_top=100e-6)
    r, rho, n = 1.82e-6, 2730.0, 600
    m = rho * 4 / 3 * np.pi * r**3
    mdot, interval = 20 * m / 1e-5, 1e-5  # 20 particles per batch
    stream = StreamInsertion(dom, Body(r), 80e-6, 40e-6, mdot, m, interval, n, v_ad=0.5, v_vf=0.5)
    ps = make_spheres(np.tile([10e-6, 10e-6, 80e-6], (n, 1)), r, rho, active=np.zeros(n, bool))
    rng = np.random.default_rng(5)
    for k in range(6):  # particles stay where they are placed: every batch must avoid all earlier ones
        t = k * interval
        ps, added = stream.insert(ps, t, rng)
        inserted = int(np.sum(np.asarray(ps.active)))
        assert abs(inserted * m - min(n * m, mdot * (t + interval))) <= m  # never more than one particle off
    act = np.asarray(ps.active)
    x = np.asarray(ps.position)[act]
    i, j = all_pairs(len(x))
    assert np.linalg.norm(min_image(x[j] - x[i], dom), axis=1).min() >= 2 * r * (1 - 1e-12)
    assert np.all((x[:, 2] >= 60e-6 + r) & (x[:, 2] <= 100e-6 - r))
    v = np.asarray(ps.velocity)[act][:, 2]
    assert v.min() >= -1.0 and v.max() <= 0.0
    np.testing.assert_allclose(np.asarray(ps.force)[act][:, 2], -9.81 * m, rtol=1e-12)


def test_stream_case_checks():
    from jaxdem.host.config import load_case
    base = """
[run]
duration = 1e-4
[particles]
count = 100
[domain]
lx = 30e-6
ly = 30e-6
lz = 300e-6
[insertion]
kind = "stream"
"""
    with pytest.raises(ConfigError, match=r"mass_flow_rate = 0.0 .* needs a mass flow rate > 0"):
        load_case(base, is_text=True)
    with pytest.raises(ConfigError, match=r"\[insertion\] interval = 0.001 .* fills the factory"):
        load_case(base + "mass_flow_rate = 1e-6\ninterval = 1e-3\n", is_text=True)
    with pytest.raises(ConfigError, match=r"factory_center = 0.00029"):
        load_case(base + "mass_flow_rate = 1e-9\nfactory_center = 290e-6\nfactory_height = 40e-6\n", is_text=True)
