"""Observables for gradient-based calibration: each a differentiable function of short DEM runs.

Every constructor returns ``observe(values) -> (K,) array`` for a Material with the fields in ``values``
(a dict name -> scalar, traced) replaced. ``observe.differentiation`` says how ``calibration.fit``
takes its derivatives: "reverse" (gradients through the checkpointed rollout) or "forward" (one
tangent per parameter; superquadric contacts solve their midway point in a ``while_loop``, which JAX
differentiates forward only). ``observe.labels`` names the K entries.

- ``pair_impact``: the restitution of a head-on impact of two equal bodies (spheres, or the paper's
  cubes at named orientations) at a set of impact speeds;
- ``pressed_pair``: the normal force of two bodies pressed together and pulled apart at a fixed
  displacement rate (loading and unloading), as a displacement-controlled press measures it;
- ``cluster_compaction``: the force on a plate that presses a small cluster lying on the bottom plate.

Restitution of an impact at speed v (``pair_impact``):

    e(v) = <(v_B - v_A) . x>_{last quarter} / v     [-]

the relative normal velocity after the impact averaged over the run's last quarter (at the ends of
its chunks), over the impact speed. A captured pair oscillates about zero relative velocity while its
damping dies out, so e is near 0 there and goes on continuously into the rebounding side: the capture
threshold is a steep but continuous place of e(v), not a jump.

Sub-step phase. The contact laws switch at delta = 0 (JKR's -(8/9) F_c snaps on and off there), so a
time-stepped impact takes an impulse of a whole step more or less as a parameter moves the crossing
past a step boundary: e(parameter) is a staircase with steps ~ F_c dt / (m v). ``phases = M`` runs
each speed M times with the initial gap shifted by v dt j / M (j = 0..M-1), which spreads the
crossings evenly over a step, and averages: the stairs are M times smaller and M times closer.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.device._pytree import replace
from jaxdem.device.compiler import jit
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.domain import Domain
from jaxdem.device.engine import even_exponent, make_engine
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material, effective_youngs_modulus, rayleigh_time
from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.shapes.superquadric import bounding_radius, support_point, volume_equivalent_radius
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.shapes.superquadric import make_superquadrics
from jaxdem.device.step import run_chunk
from jaxdem.device.walls import Motion, floor_and_lid

PAPER_CUBE = (1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0)  # a, b, c [m], n1, n2 (paper Table 1)
SHAPES = ("sphere", "cube")


class ObservableError(ValueError):
    """Bad observable input: names the argument, the value and what is allowed."""


def _compiled(observe):
    """``observe`` as one compiled program for every caller: the values cast to float64 arrays first, so
    that a call with Python numbers and one with the arrays a fit passes run the same program (JAX compiles
    a weakly typed Python float and a float64 array as two signatures). Inside another trace (a caller's
    ``grad``, ``jvp`` or ``jit``) it is traced into that program."""
    program = jit(observe)

    @functools.wraps(observe)
    def compiled(values):
        return program({k: jnp.asarray(v, jnp.float64) for k, v in values.items()})
    compiled.compiled = True  # calibration.fit calls it as it is (no program of its own around it)
    return compiled


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


# a cube's orientation for a head-on impact along x, the same for both bodies (a cube is point symmetric,
# so the two then meet mirror-symmetrically: the force acts along x through both centres, no torque)
ORIENTATIONS = {
    "face": np.array([1.0, 0.0, 0.0, 0.0]),  # face to face
    "edge": _axis_angle([0, 0, 1], math.pi / 4),  # edge to edge (an edge parallel to z leads)
    "corner": _axis_angle([0, 1, -1], math.acos(1 / math.sqrt(3))),  # corner to corner (a body diagonal along x)
    "tilted": _axis_angle([0, 0, 1], math.radians(20.0)),  # faces turned 20 degrees: an oblique face contact
}


def _check_speeds(speeds):
    speeds = np.asarray(speeds, float)
    if speeds.ndim != 1 or speeds.size == 0 or np.any(~np.isfinite(speeds)) or np.any(speeds <= 0):
        raise ObservableError(f"impact speeds {np.ravel(speeds).tolist()} are not allowed: give positive, finite "
                              "speeds [m/s]")
    return speeds


def _check_run(steps, chunk):
    if steps % chunk or steps < 4 * chunk:
        raise ObservableError(f"steps = {steps} is not allowed: a multiple of chunk = {chunk}, at least 4 chunks")


def _body(shape, orientation, cube):
    """(quaternion, half extent along x [m]) of a cube at a named orientation (both bodies of a pair alike)."""
    if shape != "cube":
        raise ObservableError(f"shape {shape!r} is not allowed: one of {', '.join(SHAPES)}")
    if orientation not in ORIENTATIONS:
        raise ObservableError(f"orientation {orientation!r} is not allowed: one of {', '.join(ORIENTATIONS)}")
    q = ORIENTATIONS[orientation]
    R = np.asarray(quaternion_to_matrix(jnp.asarray(q)))
    ex_body = R.T @ np.array([1.0, 0.0, 0.0])
    half = float(np.asarray(support_point(jnp.asarray(ex_body), jnp.asarray(cube))) @ ex_body)
    return q, half


def _with_values(params, values):
    if not values:
        return params
    return replace(params, material=replace(params.material, **{
        k: jnp.reshape(jnp.asarray(x, jnp.float64), (1,)) for k, x in values.items()}))


def _engine_for(shape, model, material, radius, cube, domain, skin):
    """The engine of a pair of bodies: every pair listed (``neighbors.all_pairs_list``), no cell search."""
    if shape == "sphere":
        return make_engine(domain, ForceModel(model), max_radius=radius, d_max=material.d_max, skin=skin,
                           all_pairs=True)
    return make_engine(domain, ForceModel(model), max_radius=float(bounding_radius(*cube)), d_max=material.d_max,
                       skin=skin, geometry=pair_geometry("superquadric", shape_exponent=even_exponent(cube[3], cube[4])),
                       all_pairs=True)


def _pair_state(engine, params, shape, material, radius, cube, pos, vel, orientation):
    if shape == "sphere":
        ps = make_spheres(pos, radius, material.density, velocity=vel)
    else:
        ps = make_superquadrics(pos, cube, material.density, velocity=vel, orientation=np.stack([orientation] * 2))
    # the callers compute the forces at t = 0 in their own programs (of the parameters observed)
    return engine.initial_state(ps, params, pair_capacity=8, candidate_capacity=8, near_capacity=8, forces=False)


def pair_impact(material: Material, speeds, model="jkr", radius=1.82e-6, gap=2e-8, steps=3000, chunk=100,
                dt=None, shape="sphere", orientations=("face",), cube=PAPER_CUBE, phases=1):
    """``observe(values) -> e``: the restitution of a head-on impact of two equal bodies at each impact
    speed in ``speeds`` [m/s] (and, for cubes, each orientation in ``orientations``: entries
    orientation-major, ``observe.labels``). shape: "sphere" (of ``radius`` [m]) or "cube" (the
    superquadric ``cube`` = (a, b, c, n1, n2), both bodies at the same named orientation of
    ``ORIENTATIONS``). gap: initial surface gap [m]; steps: run length (a multiple of ``chunk``; long
    enough for the slowest pair to close its gap and separate); dt: time step (default 0.2 of the
    Rayleigh time of the volume-equivalent sphere); phases: runs per entry with the gap shifted across
    one step (module docstring), averaged. All runs go as one vmapped batch."""
    speeds = _check_speeds(speeds)
    _check_run(steps, chunk)
    if int(phases) != phases or phases < 1:
        raise ObservableError(f"phases = {phases} is not allowed: a whole number >= 1")
    phases = int(phases)
    if shape == "sphere":
        orientations = ("sphere",)
        bodies = [(None, radius)]
        r_eq, r_bound = radius, radius
    else:
        if isinstance(orientations, str) or not len(orientations):
            raise ObservableError(f"orientations {orientations!r} are not allowed: a list of names of "
                                  f"{', '.join(ORIENTATIONS)}")
        bodies = [_body(shape, o, cube) for o in orientations]
        r_eq, r_bound = float(volume_equivalent_radius(*cube)), float(bounding_radius(*cube))
    dt = dt or 0.2 * rayleigh_time(r_eq, material.density, material.youngs_modulus, material.poisson_ratio)
    box = 40 * r_bound
    # long enough in x that a rebounding pair (separating at most at the impact speed) cannot meet again
    # through the periodic boundary within the run, which would read as a capture
    lx = max(box, 8 * r_bound + 1.5 * float(np.max(speeds)) * steps * dt)
    domain = Domain(lx=lx, ly=box, z_bottom=0.0, z_top=box, periodic_z=True)
    engine = _engine_for(shape, model, material, radius, cube, domain, skin=0.3 * r_bound)
    params = make_params(material, dt=dt, gravity=(0.0, 0.0, 0.0))
    c = 0.5 * box
    states, vs, labels = [], [], []
    for name, (q, half) in zip(orientations, bodies):
        for v in speeds:
            labels.append(f"{name} {v:g} m/s" if shape != "sphere" else f"{v:g} m/s")
            for j in range(phases):
                g = gap + v * dt * j / phases
                pos = np.array([[0.5 * lx - half - g / 2, c, c], [0.5 * lx + half + g / 2, c, c]])
                vel = np.array([[v / 2, 0, 0], [-v / 2, 0, 0]])
                states.append(_pair_state(engine, params, shape, material, radius, cube, pos, vel, q))
                vs.append(v)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    n_chunks = steps // chunk
    tail = max(1, n_chunks // 4)
    chunk_run = jax.checkpoint(lambda s, prm: run_chunk(engine.step, s, prm, chunk))  # as every rollout chunk

    def one(state, prm, v):
        state = engine.refresh_forces(state, prm)  # the forces at t = 0 of these parameters

        def body(s, _):  # one loop over the chunks, the step in the program once: the relative velocity at each end
            s = chunk_run(s, prm)
            vel = s.particles.velocity
            return s, vel[1, 0] - vel[0, 0]
        _, rel = jax.lax.scan(body, state, None, length=n_chunks)
        return jnp.mean(rel[n_chunks - tail:]) / v

    v_all = jnp.asarray(vs)

    def observe(values):
        e = jax.vmap(one, in_axes=(0, None, 0))(batch, _with_values(params, values), v_all)
        return jnp.mean(jnp.reshape(e, (-1, phases)), axis=1)
    observe = _compiled(observe)  # one program for a call from the host (not op by op)

    observe.differentiation = "reverse" if shape == "sphere" else "forward"
    observe.labels = labels
    observe.abscissa = np.tile(speeds, len(orientations))
    return observe


def pressed_pair(material: Material, overlaps, model="jkr", radius=1.82e-6, shape="sphere", orientation="face",
                 cube=PAPER_CUBE, start_gap=2e-8, rate=0.01, steps=None):
    """``observe(values) -> F``: the normal force [N] (positive: repulsive) between two bodies pressed
    together at the relative speed ``rate`` [m/s] from a surface gap ``start_gap`` [m] to the largest of
    ``overlaps`` [m], then pulled apart at the same speed back to the gap, read at each overlap in
    ``overlaps`` on loading and then on unloading (entries: loading first, ``observe.labels``).

    The motion is prescribed (displacement control, as in a press or an AFM): the engine's contact
    forces are evaluated along the path, with the tangential springs and (cubes) the midway warm
    starts carried from one position to the next, and the damping sees the relative velocity. The
    path has ``steps`` positions each way (default: enough that one step moves 1 % of the largest
    overlap). Elastic and adhesive parts are the contact law's; the damping part is
    eta_n(e) rate, of opposite sign on loading and unloading, which makes the two branches differ (at the
    deepest overlap the motion turns, at rest: both read the contact law there)."""
    overlaps = np.asarray(overlaps, float)
    if overlaps.ndim != 1 or overlaps.size == 0 or np.any(~np.isfinite(overlaps)):
        raise ObservableError(f"overlaps {np.ravel(overlaps).tolist()} are not allowed: give finite overlaps [m] "
                              "(negative: a gap)")
    if not np.all(overlaps > -start_gap):
        raise ObservableError(f"overlaps {overlaps.tolist()} are not allowed: each must exceed -start_gap = "
                              f"{-start_gap:g} m (the path starts at that gap)")
    if not rate > 0:
        raise ObservableError(f"rate = {rate} is not allowed: a positive speed [m/s]")
    deepest = float(np.max(overlaps))
    if deepest <= 0:
        raise ObservableError(f"overlaps {overlaps.tolist()} are not allowed: the largest must be > 0 (a contact)")
    travel = deepest + start_gap
    steps = int(steps or max(200, math.ceil(100 * travel / deepest)))
    if shape == "sphere":
        q, half, r_bound = None, radius, radius
    else:
        q, half = _body(shape, orientation, cube)
        r_bound = float(bounding_radius(*cube))
    box = 40 * r_bound
    domain = Domain(lx=box, ly=box, z_bottom=0.0, z_top=box, periodic_z=True)
    engine = _engine_for(shape, model, material, radius, cube, domain, skin=0.3 * r_bound)
    dx = travel / steps
    dt = dx / rate
    params = make_params(material, dt=dt, gravity=(0.0, 0.0, 0.0))
    c = 0.5 * box
    pos0 = np.array([[c - half - start_gap / 2, c, c], [c + half + start_gap / 2, c, c]])
    vel = np.array([[rate / 2, 0, 0], [-rate / 2, 0, 0]])
    state0 = _pair_state(engine, params, shape, material, radius, cube, pos0, vel, q)
    # the path: overlap -start_gap + k dx, k = 1..steps (loading), then back (unloading)
    approach = -start_gap + dx * np.arange(1, steps + 1)
    path = np.concatenate([approach, approach[::-1][1:]])
    sign = np.concatenate([np.ones(steps - 1), [0.0], -np.ones(steps - 1)])  # +: approaching; at rest at the turn
    nb = state0.neighbors

    def forces_along(prm):
        def body(carry, xs):
            tang, pstate = carry
            overlap, s = xs
            p = state0.particles
            shift = 0.5 * (overlap + start_gap)
            p = replace(p, position=p.position + jnp.stack([jnp.array([shift, 0.0, 0.0]),
                                                            jnp.array([-shift, 0.0, 0.0])]),
                        velocity=jnp.asarray(vel) * s)
            fr = engine._forces(p, nb.i, nb.j, tang, state0.wall_tangential, pstate, prm, state0.step)
            # the pass above does not advance the springs (dt 0): along a head-on path they stay 0
            return (fr.tangential, fr.pair_state), fr.force[1, 0]
        _, f = jax.lax.scan(body, (state0.tangential, state0.pair_state), (jnp.asarray(path), jnp.asarray(sign)))
        return f

    load_k = np.rint((overlaps + start_gap) / dx).astype(int) - 1  # index on the path at each overlap
    unload_k = 2 * steps - 2 - load_k
    pick = jnp.asarray(np.concatenate([load_k, unload_k]))

    def observe(values):
        return forces_along(_with_values(params, values))[pick]
    observe = _compiled(observe)  # one program for a call from the host (not op by op)

    observe.differentiation = "reverse" if shape == "sphere" else "forward"
    observe.labels = [f"loading {o:.3g} m" for o in overlaps] + [f"unloading {o:.3g} m" for o in overlaps]
    observe.abscissa = np.concatenate([overlaps, overlaps])
    observe.path_overlaps = np.concatenate([path[load_k], path[unload_k]])  # the overlaps read (on the grid)
    # residual scale [N]: the Hertz force at the deepest overlap or the JKR pull-off force, the larger
    r_eq = radius if shape == "sphere" else float(volume_equivalent_radius(*cube))
    E_eff = effective_youngs_modulus(material.youngs_modulus, material.poisson_ratio, material.youngs_modulus,
                                     material.poisson_ratio)
    observe.scale = max(4 / 3 * E_eff * math.sqrt(0.5 * r_eq) * deepest ** 1.5,
                        3 * math.pi * material.surface_energy * 0.5 * r_eq)
    return observe


def _loose_cluster(count, radius, width, z_low, z_high, rng, tries_per_sphere=2000, block=1024):
    """``count`` non-overlapping sphere centres by random sequential addition in the periodic square of side
    ``width`` and z in [z_low, z_high] [m] (gaps of at least 2 % of the radius): each candidate drawn in turn
    is kept if it is clear of every centre kept before it, up to ``tries_per_sphere`` x ``count`` candidates.
    Candidates are drawn ``block`` at a time (the same stream as one at a time) and tested against the
    centres kept before the block at once."""
    low, high = np.array([0.0, 0.0, z_low]), np.array([width, width, z_high])

    def clear(x, centres):  # (k,) bool: each of the k candidates x clear of every centre
        d = x[:, None, :] - centres[None, :, :]
        d[..., :2] -= width * np.round(d[..., :2] / width)
        return ~np.any(np.einsum("kij,kij->ki", d, d) < (2.04 * radius) ** 2, axis=1)

    pos = np.empty((0, 3))
    tries = tries_per_sphere * count
    while tries > 0:
        xs = rng.uniform(low, high, size=(min(block, tries), 3))
        tries -= len(xs)
        before = len(pos)
        for x in xs[clear(xs, pos)]:  # in the order drawn; each also clear of those kept from this block
            if len(pos) == before or clear(x[None], pos[before:])[0]:
                pos = np.vstack([pos, x])
                if len(pos) == count:
                    return pos
    raise ObservableError(f"count = {count} spheres do not fit loosely in a {width:g} m square column "
                          f"{z_high - z_low:g} m tall: give fewer or a wider column")


def cluster_compaction(material: Material, count=20, model="jkr", radius=1.82e-6, seed=0, width=None, height=None,
                       travel=None, steps=4000, chunk=100, readings=4, dt=None):
    """``observe(values) -> F``: the force [N] a loose cluster of ``count`` spheres puts on a top plate
    that moves down at constant speed and compacts it onto the (adhesive) bottom plate, averaged over
    ``readings`` equal windows of the plate's travel (entries in travel order, ``observe.labels``).

    The cluster: random sequential addition (``seed``) in a periodic square column of side ``width``
    (default 6 radii) from z = radius to ``height`` (default: a solid fraction of 0.15); no gravity; at
    rest. The top plate (contact only, no adhesion, as every top plate here) starts at ``height`` + a
    radius and moves down by ``travel`` [m] (default: to the height of a solid fraction of 0.45) in
    ``steps`` steps of ``dt`` (default 0.2 Rayleigh times). The plate force is read at the end of each
    chunk of ``chunk`` steps. A granular rearrangement is chaotic: the pathwise derivative of a long run
    follows one trajectory's rearrangements (docs/results.md measures its scatter over seeds against the
    run length)."""
    _check_run(steps, chunk)
    if int(count) != count or count < 2:
        raise ObservableError(f"count = {count} is not allowed: a whole number >= 2")
    n_chunks = steps // chunk
    if int(readings) != readings or readings < 1 or n_chunks % readings:
        raise ObservableError(f"readings = {readings} is not allowed: a whole number >= 1 that divides the "
                              f"{n_chunks} chunks")
    width = width or 6.0 * radius
    volume = count * 4.0 / 3.0 * math.pi * radius ** 3
    height = height or volume / (0.15 * width ** 2)
    z0 = height + radius
    travel = travel or z0 - volume / (0.45 * width ** 2)
    if not 0 < travel < z0 - 2 * radius:
        raise ObservableError(f"travel = {travel:g} m is not allowed: between 0 and the column's {z0 - 2 * radius:g} m")
    pos = _loose_cluster(int(count), radius, width, radius * 1.02, height, np.random.default_rng(seed))
    dt = dt or 0.2 * rayleigh_time(radius, material.density, material.youngs_modulus, material.poisson_ratio)
    speed = travel / (steps * dt)
    lid = Motion("velocity", speed=speed)  # the lid moves down (into the column) at the plate speed
    domain = Domain(lx=width, ly=width, z_bottom=0.0, z_top=z0, walls=floor_and_lid(0.0, z0, lid=lid))
    engine = make_engine(domain, ForceModel(model), max_radius=radius, d_max=material.d_max, skin=0.3 * radius,
                         all_pairs=True)  # every pair listed: a compacting cluster can never overflow its list
    params = make_params(material, dt=dt, gravity=(0.0, 0.0, 0.0))
    state0 = engine.initial_state(make_spheres(pos, radius, material.density), params, forces=False)  # observe's

    def plate_force(sim):  # force of the particles on the lid at the last step, + up [N]
        return sim.wall_force[1, 2]

    chunk_run = jax.checkpoint(lambda s, prm: run_chunk(engine.step, s, prm, chunk))

    def observe(values):
        prm = _with_values(params, values)
        sim = engine.refresh_forces(state0, prm)

        def body(s, _):
            s = chunk_run(s, prm)
            return s, plate_force(s)
        end, f = jax.lax.scan(body, sim, None, length=n_chunks)
        f = jnp.mean(jnp.reshape(f, (readings, -1)), axis=1)
        return jnp.where(end.status == 0, f, jnp.nan)  # a run that stopped (overlap beyond the limit) reads NaN
    observe = _compiled(observe)  # one program for a call from the host (not op by op)

    observe.differentiation = "reverse"
    observe.labels = [f"plate travel {(k + 0.5) / readings * travel:.3g} m" for k in range(readings)]
    observe.abscissa = (np.arange(readings) + 0.5) / readings * travel
    observe.scale = 3 * math.pi * max(material.surface_energy, 1e-6) * 0.5 * radius  # the JKR pull-off force
    observe.plate_speed = speed
    return observe
