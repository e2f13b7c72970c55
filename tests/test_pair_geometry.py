"""Particle geometry as a pluggable pair: shape families by name, each owning its
per-pair state, and a mixed sphere-cube run."""
import math

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import build, build_superquadrics, run_until
from jaxdem.device.shapes import geometry_names, pair_geometry
from jaxdem.device.shapes.superquadric import MIDWAY_STATE
from jaxdem.device.engine import make_engine
from jaxdem.device.materials import Material
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.shapes.superquadric import make_superquadrics
from jaxdem.host.io import read_checkpoint, write_checkpoint

A = 1.5e-6
CUBE = [A, A, A, 8.0, 8.0]


def test_shape_families_by_name_declare_their_pair_state():
    assert set(geometry_names()) >= {"sphere", "superquadric"}
    sphere, cube = pair_geometry("sphere"), pair_geometry("superquadric", shape_exponent=8)
    assert (sphere.pair_state, sphere.rigid_rotation, sphere.buffered) == (0, False, False)
    assert (cube.pair_state, cube.rigid_rotation, cube.buffered) == (MIDWAY_STATE, True, True)
    assert cube.shape_exponent == 8 and hash(cube) == hash(pair_geometry("superquadric", shape_exponent=8))
    with pytest.raises(ValueError, match=r"'cylinder' is not a registered shape family; allowed: .*sphere.*superquadric"):
        pair_geometry("cylinder")


@pytest.mark.slow  # compiles a superquadric engine
def test_spheres_carry_no_pair_state_and_superquadrics_carry_the_midway_warm_start(tmp_path):
    r = 1.82e-6
    _, _, s = build([[10e-6, 20e-6, 20e-6], [10e-6 + 2 * r + 1e-8, 20e-6, 20e-6]], [[0, 0, 0], [0, 0, 0]], radius=r)
    assert s.pair_state.shape == (s.neighbors.capacity, 0)
    sim, _, c = build_superquadrics([[10e-6, 20e-6, 20e-6], [10e-6 + 2 * A + 2e-8, 20e-6, 20e-6]], CUBE,
                                    model="jkr+vdw", shape_exponent=8)  # 20 nm apart: within the vdW reach
    assert c.pair_state.shape == (c.neighbors.capacity, MIDWAY_STATE)
    assert float(np.max(np.asarray(c.pair_state)[:, 3])) > 0  # the near pair holds a warm start (lambda > 0)
    with pytest.raises(ValueError, match="a sphere engine got superquadric particles"):
        make_engine(sim.domain, sim.model, max_radius=2e-6, d_max=1e-8, skin=0.5e-6).check_shapes(c.particles)
    # a checkpoint written before the field was renamed (``midway``) still loads
    path = str(tmp_path / "checkpoint.h5")
    write_checkpoint(path, c, case_toml="# test")
    with h5py.File(path, "r+") as f:
        f["state"].move("pair_state", "midway")
    back, _ = read_checkpoint(path)
    np.testing.assert_array_equal(np.asarray(back.pair_state), np.asarray(c.pair_state))


def _capacities(s):
    return s.neighbors.capacity, s.neighbors.candidate_capacity, s.neighbors.near_capacity


def _mixed_state(sphere_x, cube_x, speed, r, density):
    """A sphere at sphere_x moving +x and a face-on cube at cube_x moving -x (one particle state)."""
    sph = make_spheres(np.array([[sphere_x, 20e-6, 20e-6]]), r, density, velocity=np.array([[speed / 2, 0, 0]]))
    cub = make_superquadrics(np.array([[cube_x, 20e-6, 20e-6]]), CUBE, density,
                             velocity=np.array([[-speed / 2, 0, 0]]), orientation=np.array([[1.0, 0, 0, 0]]))
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), sph, cub)


@pytest.mark.slow
def test_mixed_sphere_cube_collision_rebounds_with_the_restitution_and_conserves_momentum():
    """A sphere hits a cube's face head-on: Tsuji damping on a Hertzian contact gives the input
    restitution whatever the geometry's stiffness, the pair forces are equal and opposite, and the
    centre-line contact puts no torque on either body."""
    speed, r, gap = 0.2, 1.82e-6, 2e-8
    mat = Material(restitution=0.3, surface_energy=0.0)
    x = [20e-6 - r - gap / 2, 20e-6 + A + gap / 2]
    # the engine's own state two cubes where the pair will be (0.33 um apart): the pair's capacities, so one chunk
    # program gives both states their forces at t = 0 and runs the collision
    sim, params, cubes = build_superquadrics([[x[0], 20e-6, 20e-6], [x[1], 20e-6, 20e-6]], CUBE, model="hertz",
                                             material=mat, dt=1e-9, chunk_steps=2000)
    s = sim.initial_state(_mixed_state(x[0], x[1], speed, r, mat.density), params, chunk_steps=2000)
    assert _capacities(s) == _capacities(cubes)
    p0 = np.asarray(s.particles.mass)[:, None] * np.asarray(s.particles.velocity)
    s = run_until(sim, params, s, 6000, chunk=2000)
    assert int(s.status) == 0 and int(s.contacts) == 0
    v = np.asarray(s.particles.velocity)
    e = (v[1, 0] - v[0, 0]) / speed
    assert e == pytest.approx(0.3, abs=0.01)
    p1 = np.asarray(s.particles.mass)[:, None] * v
    np.testing.assert_allclose(p1.sum(0), p0.sum(0), rtol=0, atol=1e-9 * np.abs(p0).max())
    w = np.asarray(s.particles.angular_velocity)
    assert np.abs(w).max() * A < 1e-6 * speed
    assert math.isfinite(float(s.max_overlap_ratio))
