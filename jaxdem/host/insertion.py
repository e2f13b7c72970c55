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
    """What placement needs of the particles: bounding radius [m] and, for non-spheres, the half extents
    (a, b, c) [m] of the body-frame box (None: spheres). A scalar radius and a (3,) tuple: every particle
    alike; an (n,) radius and (n, 3) half extents: one row per particle (a size distribution)."""

    bounding_radius: float | np.ndarray
    half_extents: tuple | np.ndarray | None = None

    @property
    def uniform(self):
        """True when every body has the same bounding radius (one size)."""
        return np.ndim(self.bounding_radius) == 0

    @property
    def largest(self):
        """The largest bounding radius [m]."""
        return float(np.max(self.bounding_radius))

    def radii(self, n):
        """(n,) the bounding radii [m] of n bodies."""
        return np.broadcast_to(np.asarray(self.bounding_radius, np.float64), (n,))

    def halves(self, n):
        """(n, 3) the half extents [m] of n bodies' boxes (None: placed by bounding sphere)."""
        return None if self.half_extents is None else np.broadcast_to(np.asarray(self.half_extents, np.float64), (n, 3))

    def take(self, idx):
        """The bodies of the particles ``idx`` (all of them alike: this Body)."""
        if self.uniform:
            return self
        return Body(np.asarray(self.bounding_radius)[idx],
                    None if self.half_extents is None else np.asarray(self.half_extents)[idx])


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
def _boxes_overlap_jit(d, q_a, q_b, half_a, half_b, clearance):
    return obb_overlap(d, quaternion_to_matrix(q_a), half_a, quaternion_to_matrix(q_b), half_b, clearance)


def _boxes_overlap(d, q_a, q_b, half_a, half_b, clearance):
    """Oriented-box overlap of pairs (box centres 0 and d, orientations q_a, q_b, half extents (m, 3))
    widened by clearance; padded to a power of two so that few sizes compile."""
    m = len(d)
    size = max(64, 1 << (m - 1).bit_length())
    pad = lambda a, fill: np.concatenate([a, np.broadcast_to(fill, (size - m,) + a.shape[1:])])  # noqa: E731
    ident = np.array([1.0, 0, 0, 0])
    out = _boxes_overlap_jit(pad(d, 1.0), pad(q_a, ident), pad(q_b, ident), pad(half_a, half_a[0]),
                             pad(half_b, half_b[0]), jnp.asarray(clearance, jnp.float64))
    return np.asarray(out)[:m]


def place_particles(domain: Domain, n: int, body: Body, z_min: float, z_max: float, rng, existing=None,
                    existing_orientation=None, clearance=0.0, max_attempts_factor=400, existing_body=None):
    """Place n particles without overlap; return (positions (n, 3) [m], orientations (n, 4)).

    Centres are uniform in [0, Lx) x [0, Ly) x [z_min + r_b, z_max - r_b] (r_b the particle's
    bounding radius, so no particle crosses the region's planes or a plate); orientations are
    uniform (non-spheres) or the identity (spheres). ``body``: the particles' bodies (one for all or
    one row each; row k of the result is particle k). existing: (K, 3) centres of particles already in
    the domain, existing_orientation their (K, 4) quaternions (non-spheres), existing_body their
    bodies (default: ``body`` when it is one for all).
    Each round draws candidates for the particles still to place (of several sizes: for a band of the
    largest, placed before the next band starts, so that small ones do not fill the room large ones
    need); a candidate clear of everything is given to the next unplaced particle of its size.
    Raises InsertionError naming how many could not be placed and where.
    """
    if n == 0:  # nothing to place (the region is not checked)
        return np.zeros((0, 3)), np.zeros((0, 4))
    sphere = body.half_extents is None
    rb, hb = body.radii(n).copy(), body.halves(n)
    ex = np.zeros((0, 3)) if existing is None else np.asarray(existing, np.float64).reshape(-1, 3)
    if existing_body is None and len(ex) and not body.uniform:
        raise ValueError("place_particles: particles of several sizes among existing ones need existing_body")
    if existing_body is None:  # no particles there, or all of the one size
        existing_body = body if body.uniform else Body(0.0, None if sphere else (0.0, 0.0, 0.0))
    ex_r, ex_h = existing_body.radii(len(ex)), existing_body.halves(len(ex))
    r_big = max(body.largest, float(ex_r.max()) if len(ex) else 0.0)
    reach = r_big + body.largest + clearance
    lo = max(z_min, domain.z_bottom) + rb + 0.5 * clearance
    hi = min(z_max, domain.z_top) - rb - 0.5 * clearance
    if np.any(hi < lo):
        raise InsertionError(f"insertion region z in [{z_min:.4g}, {z_max:.4g}] m is thinner than a particle "
                             f"(bounding diameter 2 r = {2 * body.largest:.4g} m)")
    # only particles that can touch the region matter
    sel = (ex[:, 2] > lo.min() - reach) & (ex[:, 2] < hi.max() + reach)
    ex, ex_r = ex[sel], ex_r[sel]
    ex_h = None if sphere else np.asarray(ex_h)[sel]
    if sphere:
        ex_q = np.tile([1.0, 0, 0, 0], (len(ex), 1))
    else:
        ex_q = np.asarray(existing_orientation, np.float64).reshape(-1, 4)[sel] if len(ex) else np.zeros((0, 4))
    placed = _Placed(ex, ex_q, ex_r, ex_h)
    n_existing = len(ex)
    out_x, out_q = np.zeros((n, 3)), np.zeros((n, 4))
    pending = np.argsort(-rb, kind="stable")  # largest first; one size: in index order
    attempts, batch = 0, max(64, n // 4)
    band = n if body.uniform else max(64, n // 16)  # sizes: the largest first, one band placed before the next
    current = pending[:band]
    while len(pending) and attempts < max_attempts_factor * n:
        if not len(current):
            current = pending[:band]
        need = len(current)
        m = min(max(batch, 2 * need), 200000)
        who = current[np.arange(m) % need]
        cand = np.column_stack([rng.uniform(0, domain.lx, m), rng.uniform(0, domain.ly, m),
                                rng.uniform(lo[who], hi[who], m)])
        cand_q = np.tile([1.0, 0, 0, 0], (m, 1)) if sphere else random_orientations(m, rng)
        batch_bodies = _Placed(cand, cand_q, rb[who], None if sphere else hb[who])
        attempts += m
        keep = np.ones(m, bool)
        if len(placed.x):
            keep = _clear_of(batch_bodies, placed, domain, clearance)
        kept = np.nonzero(keep)[0]
        if len(kept):
            kept = kept[_clear_within(batch_bodies.take(kept), domain, clearance)]
            chosen, given = _assign(kept, who, current, rb, hb)
            out_x[given], out_q[given] = cand[chosen], cand_q[chosen]
            placed = placed.plus(batch_bodies.take(chosen))
            pending = pending[~np.isin(pending, given)]
            current = current[~np.isin(current, given)]
    got = n - len(pending)
    if got < n:
        volume = domain.lx * domain.ly * (min(z_max, domain.z_top) - max(z_min, domain.z_bottom))
        solid = (np.sum(ex_r**3) + np.sum(rb**3)) * 4 / 3 * math.pi
        raise InsertionError(
            f"could place only {got} of {n} particles in z in [{z_min:.4g}, {z_max:.4g}] m "
            f"({n_existing} particles already there; {n_existing + n} bounding spheres would fill "
            f"{solid / volume:.3f} of the region): enlarge the region or insert fewer particles")
    return out_x, out_q


@dataclasses.dataclass
class _Placed:
    """Centres, orientations, bounding radii and half extents (None: spheres) of a set of particles."""

    x: np.ndarray
    q: np.ndarray
    r: np.ndarray
    h: np.ndarray | None

    def take(self, idx):
        return _Placed(self.x[idx], self.q[idx], self.r[idx], None if self.h is None else self.h[idx])

    def plus(self, other):
        return _Placed(np.vstack([self.x, other.x]), np.vstack([self.q, other.q]),
                       np.concatenate([self.r, other.r]), None if self.h is None else np.vstack([self.h, other.h]))


def _assign(kept, who, pending, rb, hb):
    """Give kept candidates (in order) to unplaced particles of the same size as the particle each was
    drawn for: (candidates used, particles they place). One size: the first len(pending) candidates, to
    the pending particles in order."""
    key = rb if hb is None else np.column_stack([rb, hb])
    if np.all(key == key[pending[0]]):
        k = min(len(kept), len(pending))
        return kept[:k], pending[:k]
    free = {}
    for p in pending:
        free.setdefault(key[p].tobytes(), []).append(p)
    chosen, given = [], []
    for c in kept:
        slots = free.get(key[who[c]].tobytes())
        if slots:
            chosen.append(c)
            given.append(slots.pop(0))
    return np.asarray(chosen, int), np.asarray(given, int)


def _pair_conflict(d, a: _Placed, b: _Placed, clearance):
    """True where the particles a[k], b[k] at centre offset d[k] (minimum image) would overlap."""
    dist = np.linalg.norm(d, axis=-1)
    hit = dist < a.r + b.r + clearance
    if a.h is None or not np.any(hit):
        return hit
    out = np.zeros_like(hit)
    idx = np.nonzero(hit)[0]
    out[idx] = _boxes_overlap(d[idx], a.q[idx], b.q[idx], a.h[idx], b.h[idx], clearance)
    return out


def _clear_of(cand: _Placed, placed: _Placed, domain, clearance):
    """Mask of candidates that overlap none of the placed particles."""
    reach = float(cand.r.max() + placed.r.max() + clearance)
    spread = float(placed.r.max() / placed.r.min()) if placed.r.min() > 0 else 1.0
    tree = _Tree(placed.x, domain, reach)
    k_most = NEIGHBOURS_CHECKED * math.ceil(spread) ** 2  # small particles crowd the reach of a large one
    k = min(k_most, len(placed.x))
    dist, idx = tree.tree.query(tree.shift(cand.x, domain), k=k, distance_upper_bound=reach)
    dist, idx = dist.reshape(len(cand.x), k), idx.reshape(len(cand.x), k)
    ok = ~(dist[:, -1] < reach) if k == k_most else np.ones(len(cand.x), bool)  # too crowded: reject
    rows, cols = np.nonzero(dist < reach)
    if len(rows):
        j = idx[rows, cols]
        d = _min_image(placed.x[j] - cand.x[rows], domain)
        bad = _pair_conflict(d, cand.take(rows), placed.take(j), clearance)
        ok[np.unique(rows[bad])] = False
    return ok


def _clear_within(cand: _Placed, domain, clearance):
    """Keep a candidate unless it overlaps an earlier kept one of the batch (drop the later member)."""
    reach = float(2.0 * cand.r.max() + clearance)
    tree = _Tree(cand.x, domain, reach)
    pairs = tree.tree.query_pairs(reach, output_type="ndarray")
    keep = np.ones(len(cand.x), bool)
    if len(pairs):
        d = _min_image(cand.x[pairs[:, 1]] - cand.x[pairs[:, 0]], domain)
        bad = _pair_conflict(d, cand.take(pairs[:, 0]), cand.take(pairs[:, 1]), clearance)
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
    Particles of several sizes: ``body`` holds one row per slot and ``slot_masses`` [kg] the slots'
    masses; slots are filled in index order and a batch brings the inserted mass to within half a
    particle of the target (particle_mass is then the mean mass).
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
    slot_masses: np.ndarray | None = None

    @property
    def z_range(self):
        """(z_low, z_high) [m] of the insertion region."""
        return self.z_center - 0.5 * self.height, self.z_center + 0.5 * self.height

    @property
    def per_batch(self):
        """Particles per insertion: mass flow rate [kg/s] x interval [s] / particle mass [kg]."""
        return self.mass_flow_rate * self.interval / self.particle_mass

    def due(self, t):
        """Particles that should have been inserted by the batch at time t [s] (inclusive)."""
        k = math.floor(t / self.interval + 1e-9)
        if self.slot_masses is None:
            return min(self.count, int(round(self.mass_flow_rate * (k + 1) * self.interval / self.particle_mass)))
        m = np.asarray(self.slot_masses, np.float64)
        target = self.mass_flow_rate * (k + 1) * self.interval
        return min(self.count, int(np.searchsorted(np.cumsum(m) - 0.5 * m, target, side="right")))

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
            x, qn = place_particles(self.domain, need, self.body.take(slots), lo, hi, rng, existing=pos[active],
                                    existing_orientation=q[active], clearance=self.clearance,
                                    existing_body=self.body.take(np.nonzero(active)[0]))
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
