"""Small builders shared by the tests."""
import os
import re

import jax
import numpy as np

import jaxdem  # noqa: F401  (float64)
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.domain import Domain
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.engine import make_engine
from jaxdem.device.shapes.sphere import make_spheres

R = 1.82e-6  # the paper cube's volume-equivalent radius [m]

SMALL_CASE = """
[run]
name = "small"
duration = 2.0e-5
chunk_steps = 100
snapshots = 2
checkpoint_every = 2
progress = false
[material]
surface_energy = 0.004
[particles]
count = 30
[domain]
lx = 24e-6
ly = 24e-6
lz = 60e-6
[insertion]
v_ad = 0.5
v_vf = 0.5
"""  # 30 spheres poured in a small periodic box: five chunks, seconds to run
RHO = 2730.0


def build(positions, velocities, model="jkr+vdw", material=None, dt=2e-9, gravity=(0, 0, 0),
          box=(40e-6, 40e-6, 40e-6), periodic_z=False, radius=R, skin=None, capacity_factor=1.25,
          max_overlap_fraction=0.5, damping_stiffness="overlap", capacities=(None, None), all_pairs=None,
          precision="double", chunk_steps=None):
    """(engine, params, state) of spheres; all_pairs (default: for 4 spheres or fewer, given no capacities):
    every pair listed, no cell search (``neighbors.all_pairs_list``). chunk_steps: the chunk length the test
    advances by (its program then gives the forces at t = 0: one compile fewer; ``Engine.initial_state``)."""
    material = material or Material()
    positions = np.asarray(positions, float)
    if all_pairs is None:
        all_pairs = len(positions) <= 4 and capacities == (None, None)
    dom = Domain(lx=box[0], ly=box[1], z_bottom=0.0, z_top=box[2], periodic_z=periodic_z)
    sim = make_engine(dom, ForceModel(model, damping_stiffness, precision=precision), max_radius=float(np.max(radius)),
                     d_max=material.d_max, skin=skin if skin is not None else 0.3 * float(np.max(radius)),
                     max_overlap_fraction=max_overlap_fraction, capacity_factor=capacity_factor, all_pairs=all_pairs)
    params = make_params(material, dt=dt, gravity=gravity)
    ps = make_spheres(np.asarray(positions, float), radius, material.density, velocity=np.asarray(velocities, float))
    return sim, params, sim.initial_state(ps, params, *capacities, chunk_steps=chunk_steps)


def kinetic_energy(state):
    from jaxdem.device.state import kinetic_energy as ke
    return ke(state.particles)


def run_until(sim, params, state, n_total, chunk=500):
    done = 0
    while done < n_total:
        k = min(chunk, n_total - done)
        state = sim.advance(state, params, k)
        done += k
    return state


def head_on_pair(speed, gap=2e-8, model="jkr", material=None, dt=2e-9, **kw):
    """Two spheres on the x axis approaching each other at relative speed `speed`."""
    x0 = 20e-6
    pos = [[x0 - R - gap / 2, 20e-6, 20e-6], [x0 + R + gap / 2, 20e-6, 20e-6]]
    vel = [[speed / 2, 0, 0], [-speed / 2, 0, 0]]
    return build(pos, vel, model=model, material=material, dt=dt, **kw)


def jax_tree_close(a, b, rtol):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=0) for x, y in zip(la, lb))


def build_superquadrics(positions, shape, orientations=None, velocities=None, model="jkr+vdw", material=None,
                        dt=2e-9, gravity=(0, 0, 0), box=(40e-6, 40e-6, 40e-6), periodic_z=False, skin=0.5e-6,
                        shape_exponent=None, angular_velocities=None, near_capacity=None, precision="double",
                        chunk_steps=None, capacities=(None, None)):
    """(engine, params, state) of superquadrics (shape: (a, b, c, n1, n2) of each, or one for all); chunk_steps:
    as ``build``'s (the first step then solves the pairs within reach as a time step does); capacities:
    (pair list, cell-search candidates) instead of the measured ones."""
    from jaxdem.device.shapes.superquadric import make_superquadrics
    material = material or Material()
    dom = Domain(lx=box[0], ly=box[1], z_bottom=0.0, z_top=box[2], periodic_z=periodic_z)
    ps = make_superquadrics(np.asarray(positions, float), shape, material.density, velocity=velocities,
                            orientation=orientations)
    if angular_velocities is not None:
        from jaxdem.device._pytree import replace
        ps = replace(ps, angular_velocity=jax.numpy.asarray(angular_velocities, float))
    sim = make_engine(dom, ForceModel(model, precision=precision), max_radius=float(np.max(ps.bounding_radius)),
                      d_max=material.d_max,
                     skin=skin, geometry=pair_geometry("superquadric", shape_exponent=shape_exponent))
    params = make_params(material, dt=dt, gravity=gravity)
    return sim, params, sim.initial_state(ps, params, *capacities, near_capacity=near_capacity, chunk_steps=chunk_steps)


def readme_blocks(language):
    """The README's fenced code blocks of one language (``python``, or ``""`` for the unlabelled command
    blocks), in order."""
    text = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")).read()
    return [b for lang, b in re.findall(r"^```(\w*)\n(.*?)^```", text, re.S | re.M) if lang == language]


def readme_gradient_block():
    """The README's ``jax.grad`` example (tests/test_differentiable.py runs it)."""
    (block,) = [b for b in readme_blocks("python") if "jax.grad(" in b]
    return block
