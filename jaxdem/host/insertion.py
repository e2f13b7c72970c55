"""Particle insertion (paper §4): overlap-free random placement, at once or as a stream.

Placement draws candidate centres uniformly in a region (the full periodic
cross-section between two heights) and keeps a candidate only when it overlaps
neither a plate nor any particle already there nor an earlier candidate of the
same batch, periodic images in x and y included. Spheres are tested exactly
(centre distance >= r_i + r_j + clearance). Superquadrics are first tested by
their bounding spheres; a pair whose bounding spheres meet is then tested by
the separating-axis test of the two oriented bounding boxes (a superquadric
with n1, n2 >= 2 lies inside its box), so the true shapes never overlap while
the placement can reach the packing fractions of the paper (0.2, Fig. 6)
that non-overlapping bounding spheres cannot (they jam near 0.2 for the
paper's cube). Candidates are tested in batches against a periodic k-d tree.

Velocities follow paper Eq. 15: v = (0, 0, -v_ad + c v_vf), c ~ U[-1, 1].

Stream insertion (``StreamInsertion``) feeds a factory region at a fixed mass
flow rate: every ``interval`` seconds a batch of particles is activated in
the preallocated state (capacity allocated once; particles not yet inserted
are inactive and in no neighbour row). Batch k (k = 0, 1, ...) at time
t_k = k interval brings the cumulative count to round(mdot (t_k + interval) / m),
so the mass inserted never lags the target by more than one particle.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from jaxdem.device._pytree import replace
from jaxdem.device.shapes.superquadric import obb_overlap
from jaxdem.device.domain import Domain
from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.state import random_orientations

NEIGHBOURS_CHECKED = 32  # bounding-sphere neighbours tested per candidate (more: rejected, conservative)


class InsertionError(RuntimeError):
    """Raised when the requested particles cannot be placed (how many, where)."""


@dataclasses.dataclass(frozen=True)
class Body:
    """What placement needs of a particle kind: bounding radius [m] and, for a
    non-sphere, the half extents (a, b, c) [m] of its body-frame box (None: a sphere)."""

    bounding_radius: float
    half_extents: tuple | None = None


def _min_image(d, domain: Domain):
    d = d.copy()
    d[..., 0] -= domain.lx * np.round(d[..., 0] / domain.lx)
    d[..., 1] -= domain.ly * np.round(d[..., 1] / domain.ly)
    return d


class _Tree:
    """Periodic (x, y) k-d tree of centres; z made non-periodic by a tall box."""

    def __init__(self, points, domain: Domain, pad):
        self.z0 = domain.z_bottom - pad
        box = [domain.lx, domain.ly, 4.0 * (domain.height + 2 * pad) + 1.0]
        p = points.copy()
        p[:, 0] %= domain.lx
        p[:, 1] %= domain.ly
        p[:, 2] -= self.z0
        self.tree = cKDTree(p, boxsize=box)

    def shift(self, pts, domain):
        p = pts.copy()
        p[:, 0] %= domain.lx
        p[:, 1] %= domain.ly
        p[:, 2] -= self.z0
        return p


@jax.jit
def _boxes_overlap_jit(d, q_a, q_b, half, clearance):
    h = jnp.broadcast_to(half, d.shape)
    return obb_overlap(d, quaternion_to_matrix(q_a), h, quaternion_to_matrix(q_b), h, clearance)


def _boxes_overlap(d, q_a, q_b, half, clearance):
    """Oriented-box overlap of pairs (box centres 0 and d, orientations q_a, q_b, the same half
    extents) widened by clearance; padded to a power of two so that few sizes compile."""
    m = len(d)
    size = max(64, 1 << (m - 1).bit_length())
    pad = lambda a, fill: np.concatenate([a, np.broadcast_to(fill, (size - m,) + a.shape[1:])])  # noqa: E731
    ident = np.array([1.0, 0, 0, 0])
    out = _boxes_overlap_jit(pad(d, 1.0), pad(q_a, ident), pad(q_b, ident), jnp.asarray(half, jnp.float64),
                             jnp.asarray(clearance, jnp.float64))
    return np.asarray(out)[:m]


def place_particles(domain: Domain, n: int, body: Body, z_min: float, z_max: float, rng, existing=None,
                    existing_orientation=None, clearance=0.0, max_attempts_factor=400):
    """Place n particles without overlap; return (positions (n, 3) [m], orientations (n, 4)).

    Centres are uniform in [0, Lx) x [0, Ly) x [z_min + r_b, z_max - r_b] (r_b the
    bounding radius, so no particle crosses the region's planes or a plate);
    orientations are uniform (superquadrics) or the identity (spheres).
    existing: (K, 3) centres of particles already in the domain (same body),
    existing_orientation: their (K, 4) quaternions (superquadrics).
    Raises InsertionError naming how many could not be placed and where.
    """
    rb = float(body.bounding_radius)
    sphere = body.half_extents is None
    reach = 2.0 * rb + clearance
    lo = max(z_min, domain.z_bottom) + rb + 0.5 * clearance
    hi = min(z_max, domain.z_top) - rb - 0.5 * clearance
    if hi < lo:
        raise InsertionError(f"insertion region z in [{z_min:.4g}, {z_max:.4g}] m is thinner than a particle "
                             f"(bounding diameter 2 r = {2 * rb:.4g} m)")
    ex = np.zeros((0, 3)) if existing is None else np.asarray(existing, np.float64).reshape(-1, 3)
    # only particles that can touch the region matter
    sel = (ex[:, 2] > lo - reach) & (ex[:, 2] < hi + reach)
    ex = ex[sel]
    if sphere:
        ex_q = np.tile([1.0, 0, 0, 0], (len(ex), 1))
    else:
        ex_q = np.asarray(existing_orientation, np.float64).reshape(-1, 4)[sel] if len(ex) else np.zeros((0, 4))
    placed, placed_q = ex, ex_q
    n_existing = len(ex)
    attempts, batch = 0, max(64, n // 4)
    while len(placed) - n_existing < n and attempts < max_attempts_factor * n:
        need = n - (len(placed) - n_existing)
        m = min(max(batch, 2 * need), 200000)
        cand = np.column_stack([rng.uniform(0, domain.lx, m), rng.uniform(0, domain.ly, m), rng.uniform(lo, hi, m)])
        cand_q = np.tile([1.0, 0, 0, 0], (m, 1)) if sphere else random_orientations(m, rng)
        attempts += m
        if len(placed):
            keep = _clear_of(cand, cand_q, placed, placed_q, domain, body, clearance)
            cand, cand_q = cand[keep], cand_q[keep]
        if len(cand):
            keep = _clear_within(cand, cand_q, domain, body, clearance)
            cand, cand_q = cand[keep][:need], cand_q[keep][:need]
            placed = np.vstack([placed, cand])
            placed_q = np.vstack([placed_q, cand_q])
    got = len(placed) - n_existing
    if got < n:
        volume = domain.lx * domain.ly * (hi - lo + 2 * rb)
        raise InsertionError(
            f"could place only {got} of {n} particles in z in [{z_min:.4g}, {z_max:.4g}] m "
            f"({n_existing} particles already there; {n_existing + n} bounding spheres would fill "
            f"{(n_existing + n) * 4 / 3 * math.pi * rb**3 / volume:.3f} of the region): enlarge the region "
            "or insert fewer particles")
    return placed[n_existing:], placed_q[n_existing:]


def _pair_conflict(d, qa, qb, body, clearance):
    """True where two particles at centre offset d (minimum image) would overlap."""
    dist = np.linalg.norm(d, axis=-1)
    hit = dist < 2.0 * body.bounding_radius + clearance
    if body.half_extents is None or not np.any(hit):
        return hit
    out = np.zeros_like(hit)
    idx = np.nonzero(hit)[0]
    out[idx] = _boxes_overlap(d[idx], qa[idx], qb[idx], body.half_extents, clearance)
    return out


def _clear_of(cand, cand_q, placed, placed_q, domain, body, clearance):
    """Mask of candidates that overlap none of the placed particles."""
    reach = 2.0 * body.bounding_radius + clearance
    tree = _Tree(placed, domain, reach)
    k = min(NEIGHBOURS_CHECKED, len(placed))
    dist, idx = tree.tree.query(tree.shift(cand, domain), k=k, distance_upper_bound=reach)
    dist, idx = dist.reshape(len(cand), k), idx.reshape(len(cand), k)
    ok = ~(dist[:, -1] < reach) if k == NEIGHBOURS_CHECKED else np.ones(len(cand), bool)  # too crowded: reject
    rows, cols = np.nonzero(dist < reach)
    if len(rows):
        j = idx[rows, cols]
        d = _min_image(placed[j] - cand[rows], domain)
        bad = _pair_conflict(d, cand_q[rows], placed_q[j], body, clearance)
        ok[np.unique(rows[bad])] = False
    return ok


def _clear_within(cand, cand_q, domain, body, clearance):
    """Keep a candidate unless it overlaps an earlier kept one of the batch (drop the later member)."""
    reach = 2.0 * body.bounding_radius + clearance
    tree = _Tree(cand, domain, reach)
    pairs = tree.tree.query_pairs(reach, output_type="ndarray")
    keep = np.ones(len(cand), bool)
    if len(pairs):
        d = _min_image(cand[pairs[:, 1]] - cand[pairs[:, 0]], domain)
        bad = _pair_conflict(d, cand_q[pairs[:, 0]], cand_q[pairs[:, 1]], body, clearance)
        keep[np.unique(pairs[bad].max(axis=1))] = False
    return keep


def random_positions(domain: Domain, n: int, radius: float, z_min: float, z_max: float, rng, existing=None,
                     clearance=0.0, max_attempts_factor=400):
    """n non-overlapping sphere centres [m] (see ``place_particles``)."""
    return place_particles(domain, n, Body(radius), z_min, z_max, rng, existing=existing, clearance=clearance,
                           max_attempts_factor=max_attempts_factor)[0]


def initial_velocities(n, v_ad, v_vf, rng):
    """Initial velocities of paper Eq. 15 [m/s]: (0, 0, -v_ad + c v_vf), c ~ U[-1, 1]."""
    v = np.zeros((n, 3))
    v[:, 2] = -v_ad + rng.uniform(-1.0, 1.0, n) * v_vf
    return v


@dataclasses.dataclass
class StreamInsertion:
    """A factory region fed at a fixed mass flow rate (paper §4.2), on the host.

    z_center, height: the factory's centre height and height [m] (it spans the whole
    cross-section); mass_flow_rate [kg/s]; particle_mass [kg]; interval: time between
    batches [s]; count: particles to insert in all (the state's capacity).
    ``due(t)``: the cumulative number that should be in by the batch at time t.
    """

    domain: Domain
    body: Body
    z_center: float
    height: float
    mass_flow_rate: float
    particle_mass: float
    interval: float
    count: int
    v_ad: float = 0.0
    v_vf: float = 0.0
    clearance: float = 0.0

    @property
    def z_range(self):
        return self.z_center - 0.5 * self.height, self.z_center + 0.5 * self.height

    @property
    def per_batch(self):
        return self.mass_flow_rate * self.interval / self.particle_mass

    def due(self, t):
        """Particles that should have been inserted by the batch at time t [s] (inclusive)."""
        k = math.floor(t / self.interval + 1e-9)
        return min(self.count, int(round(self.mass_flow_rate * (k + 1) * self.interval / self.particle_mass)))

    def factory_packing_fraction(self, particle_volume):
        """Solid fraction of one batch spread over the factory region [-]."""
        return self.per_batch * particle_volume / (self.domain.lx * self.domain.ly * self.height)

    def insert(self, particles, t, rng, gravity=(0.0, 0.0, -9.81)):
        """Activate the particles due at time t; returns (new ParticleState, number inserted).

        The next inactive slots (in index order) receive overlap-free positions in the
        factory, random orientations (non-spheres), Eq. 15 velocities, zero spin, and the
        force of gravity (the first half kick of velocity Verlet uses it).
        """
        active = np.asarray(particles.active)
        n_in = int(active.sum())
        need = self.due(t) - n_in
        if need <= 0:
            return particles, 0
        slots = np.nonzero(~active)[0][:need]
        if len(slots) < need:
            raise InsertionError(f"stream insertion at t = {t:.6g} s needs {need} free slots, the state has "
                                 f"{len(slots)} (capacity {len(active)})")
        lo, hi = self.z_range
        pos = np.asarray(particles.position)
        q = np.asarray(particles.orientation)
        try:
            x, qn = place_particles(self.domain, need, self.body, lo, hi, rng, existing=pos[active],
                                    existing_orientation=q[active], clearance=self.clearance)
        except InsertionError as exc:
            raise InsertionError(f"stream insertion at t = {t:.6g} s: {exc}") from None
        v = initial_velocities(need, self.v_ad, self.v_vf, rng)
        idx = jnp.asarray(slots)
        mass = np.asarray(particles.mass)[slots]
        f = mass[:, None] * np.asarray(gravity)[None, :]
        new = replace(particles,
                      position=particles.position.at[idx].set(jnp.asarray(x)),
                      velocity=particles.velocity.at[idx].set(jnp.asarray(v)),
                      orientation=particles.orientation.at[idx].set(jnp.asarray(qn)),
                      angular_velocity=particles.angular_velocity.at[idx].set(0.0),
                      force=particles.force.at[idx].set(jnp.asarray(f)),
                      torque=particles.torque.at[idx].set(0.0),
                      active=particles.active.at[idx].set(True))
        return new, need


def default_interval(height, v_ad, gravity=9.81):
    """Time for a particle starting at rest plus v_ad downwards to fall the factory height [s]:
    the root of h = v_ad t + g t^2 / 2."""
    return (-v_ad + math.sqrt(v_ad**2 + 2 * gravity * height)) / gravity
