"""Multi-sphere clumps: rigid bodies made of spheres (the representation of EDEM and DEM-Engine).

A clump template is K spheres, centres o_a in the body frame and radii r_a. Every body of a clump
engine carries the one template (``ClumpGeometry``, static: part of the compiled settings); a body's
position is its centre of mass and its orientation q (body -> lab, rotation matrix Q) places sphere a
at x + Q o_a.

Contact: every sphere of body i against every sphere of body j is a sphere-sphere contact, K^2
contacts per listed pair. With d = x_j - x_i (minimum image) and u_a = Q_i o_a, w_b = Q_j o_b:

    d_ab = d + w_b - u_a,   delta_ab = r_a + r_b - |d_ab|,   n_ab = d_ab / |d_ab|
    arm_i = u_a + (r_a - delta_ab / 2) n_ab,   arm_j = w_b - (r_b - delta_ab / 2) n_ab

so the force of each contact acts at its point on the two bodies and its torque is arm x F.
Each contact is a sphere contact: R* = r_a r_b / (r_a + r_b) from the two spheres' radii, m* from
the two bodies' masses, its own tangential spring. A wall meets each sphere of a body (K contacts
per body and wall). Rolling resistance, where on, acts per sphere contact with the bodies' relative
spin.

Mass properties are those of the summed solid spheres of density rho:

    m = rho sum_a 4/3 pi r_a^3,
    I = rho sum_a 4/3 pi r_a^3 (2/5 r_a^2 1 + |o_a|^2 1 - o_a o_a^T)

(spheres that overlap count their common volume twice, as the sum of spheres does: give a density
corrected for it where the clump's true mass matters). The template must have its centre of mass at
the origin and its principal axes along the body axes (``principal_template`` moves and turns a
template there); the state keeps the principal moments, ``radius`` the volume-equivalent radius of
the summed volume and ``bounding_radius`` max_a |o_a| + r_a.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from jaxdem.device.contact.geometry import ContactGeometry, NoStats, PairPass
from jaxdem.device.quaternion import quaternion_to_matrix
from jaxdem.device.shapes.registry import ShapeKey, register_geometry
from jaxdem.device.shapes.sphere import sphere_plane, sphere_plate, sphere_sphere
from jaxdem.device.state import CLUMP, ParticleState, particle_state


def template_mass_properties(offsets, radii):
    """(volume [m^3], centre of the summed volume (3,) [m], inertia tensor per unit density (3, 3) [m^5]
    about that centre) of spheres with centres ``offsets`` (K, 3) and ``radii`` (K,)."""
    o = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    v = 4.0 / 3.0 * np.pi * r**3
    centre = (v[:, None] * o).sum(0) / v.sum()
    c = o - centre
    inertia = np.zeros((3, 3))
    for va, ra, ca in zip(v, r, c):
        inertia += va * (0.4 * ra**2 * np.eye(3) + (ca @ ca) * np.eye(3) - np.outer(ca, ca))
    return float(v.sum()), centre, inertia


def principal_template(offsets, radii):
    """The template moved to its centre of mass and turned to its principal axes: (offsets, radii) as
    tuples for ``ClumpGeometry`` (the moments in ascending order along body x, y, z)."""
    _, centre, inertia = template_mass_properties(offsets, radii)
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    body = (np.asarray(offsets, dtype=np.float64).reshape(-1, 3) - centre) @ axes
    return tuple(tuple(float(x) for x in row) for row in body), tuple(float(x) for x in np.reshape(radii, -1))


def cube_template(side, per_edge):
    """A cube of edge ``side`` [m] as per_edge^3 touching spheres on a grid (radius side / (2 per_edge)),
    centred, axes along the cube's edges: (offsets, radii)."""
    if int(per_edge) != per_edge or per_edge < 1:
        raise ValueError(f"per_edge = {per_edge!r} is not allowed: a whole number of spheres >= 1")
    per_edge = int(per_edge)
    r = side / (2.0 * per_edge)
    axis = (np.arange(per_edge) + 0.5) * 2.0 * r - 0.5 * side
    g = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return tuple(tuple(float(x) for x in row) for row in g), (float(r),) * len(g)


@dataclasses.dataclass(frozen=True)
class ClumpGeometry:
    """The clump family: one template of spheres (``offsets`` (K, 3) [m] body frame, ``radii`` (K,) [m]),
    K^2 sphere contacts per listed pair, K per body and wall, rigid-body rotation, no pair state."""

    CASE_KEYS = {  # a case's clumps: a cube of n^3 touching spheres (cube_template)
        "edge": ShapeKey(float, 3.0e-6, "clump: edge of the cube its spheres fill (the paper's cube: 3e-6)",
                         ("positive",), "m"),
        "spheres_per_edge": ShapeKey(int, 2, "clump: spheres along each edge of the cube (n^3 touching spheres of "
                                     "radius edge / 2n; every pair of clumps has n^6 sphere contacts to evaluate)",
                                     ("int_in", 1, 4)),
    }
    offsets: tuple
    radii: tuple
    name: str = "clump"
    pair_state: int = 0
    rigid_rotation: bool = True
    tracks_motion: bool = False
    buffered: bool = False
    xla_default_emitters = False  # its sphere contacts compile faster and run as fast with the LLVM-IR emitters

    def __post_init__(self):
        o = np.asarray(self.offsets, dtype=np.float64)
        r = np.asarray(self.radii, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or o.shape[0] < 1 or r.shape != (o.shape[0],):
            raise ValueError(f"a clump template needs offsets of shape (K, 3) and K radii; got offsets of shape "
                             f"{o.shape} and {r.shape[0] if r.ndim == 1 else r.shape} radii")
        if not np.all(np.isfinite(o)) or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(f"clump sphere radii must be finite and > 0 and offsets finite; got radii {r.tolist()}")
        _, centre, inertia = template_mass_properties(o, r)
        scale = float(np.max(np.linalg.norm(o, axis=1) + r))
        off_diagonal = inertia - np.diag(np.diag(inertia))
        if np.linalg.norm(centre) > 1e-9 * scale or np.abs(off_diagonal).max() > 1e-9 * np.abs(inertia).max():
            raise ValueError("a clump template must have its centre of mass at the origin and its principal axes "
                             f"along the body axes (centre at {centre.tolist()} m): pass it through "
                             "shapes.clump.principal_template(offsets, radii)")

    @property
    def spheres(self) -> int:
        """K, the spheres of one clump."""
        return len(self.radii)

    @property
    def contacts_per_pair(self) -> int:
        """K^2: every sphere of one clump against every sphere of the other, each with its own spring."""
        return self.spheres**2

    @property
    def contacts_per_body(self) -> int:
        """K: each sphere of a clump against a wall, each with its own spring."""
        return self.spheres

    # -- mass properties and the particle factory ----------------------------------------------------
    def volume(self) -> float:
        """Summed sphere volume [m^3]."""
        return template_mass_properties(self.offsets, self.radii)[0]

    def principal_inertia(self, density):
        """(I_xx, I_yy, I_zz) [kg m^2] of one body of density ``density`` [kg/m^3]."""
        return density * np.diag(template_mass_properties(self.offsets, self.radii)[2])

    def bounding_radius(self) -> float:
        """Radius of the centred sphere enclosing every sphere of the template [m]."""
        o, r = np.asarray(self.offsets), np.asarray(self.radii)
        return float(np.max(np.linalg.norm(o, axis=1) + r))

    def particles(self, position, density, velocity=None, orientation=None, active=None,
                  material_id=None) -> ParticleState:
        """A ParticleState of clumps of this template at ``position`` (N, 3) (centres of mass)."""
        v = self.volume()
        r_eq = (3.0 * v / (4.0 * np.pi)) ** (1.0 / 3.0)
        return particle_state(position, CLUMP, r_eq, density * v, self.principal_inertia(density),
                              [r_eq, r_eq, r_eq, 2.0, 2.0], self.bounding_radius(), velocity=velocity,
                              orientation=orientation, active=active, material_id=material_id)

    # -- contact geometry ------------------------------------------------------------------------------
    def _lab_offsets(self, orientation):
        """(N, K, 3) sphere centres relative to each body's centre, lab frame."""
        return jnp.einsum("nij,kj->nki", quaternion_to_matrix(orientation), jnp.asarray(self.offsets))

    def pairs(self, particles, i, j, d, valid, state, motion=None, reach=0.0, near_capacity=0, batch_axis=None,
              staged=True, precision="double") -> PairPass:
        """K^2 sphere contacts per listed pair, pair-major (contact p K^2 + a K + b: sphere a of i, b of j); in
        float64 whatever the ``precision`` (closed form)."""
        k = self.spheres
        u = self._lab_offsets(particles.orientation)
        u_i, w_j = u[i][:, :, None, :], u[j][:, None, :, :]  # (P, K, 1, 3), (P, 1, K, 3)
        d_ab = (d[:, None, None, :] + w_j - u_i).reshape(-1, 3)
        r = jnp.asarray(self.radii)
        r_a = jnp.broadcast_to(r[None, :, None], (d.shape[0], k, k)).reshape(-1)
        r_b = jnp.broadcast_to(r[None, None, :], (d.shape[0], k, k)).reshape(-1)
        g = sphere_sphere(d_ab, r_a, r_b)
        arm_i = g.arm_i + jnp.broadcast_to(u_i, (d.shape[0], k, k, 3)).reshape(-1, 3)
        arm_j = g.arm_j + jnp.broadcast_to(w_j, (d.shape[0], k, k, 3)).reshape(-1, 3)
        return PairPass(slot=None, ok=jnp.repeat(valid, k * k), geometry=ContactGeometry(
            overlap=g.overlap, normal=g.normal, arm_i=arm_i, arm_j=arm_j), state=state, stats=NoStats(),
            overflow=jnp.asarray(False), radius=(r_a, r_b))

    def empty_stats(self):
        """No statistics (``NoStats``): a clump's contacts are sphere contacts, solved in closed form."""
        return NoStats()

    def reduce_stats(self, stats, axis):
        """The statistics as they are (there are none to sum over a batch or devices)."""
        return stats

    def wall_radius(self, particles):
        """(N K,) radius of each wall contact (sphere a of body n at n K + a)."""
        return jnp.tile(jnp.asarray(self.radii), particles.position.shape[0])

    def _spheres(self, particles):
        u = self._lab_offsets(particles.orientation)
        return (particles.position[:, None, :] + u).reshape(-1, 3), u.reshape(-1, 3)

    def plate(self, particles, z_plate, facing_up) -> ContactGeometry:
        """Each sphere of each clump against the horizontal plate at z_plate [m] (``facing_up``: the floor)."""
        x, u = self._spheres(particles)
        g = sphere_plate(x[:, 2], self.wall_radius(particles), z_plate, facing_up)
        return dataclasses.replace(g, arm_i=g.arm_i + u)

    def plane(self, particles, point, normal) -> ContactGeometry:
        """Each sphere of each clump against the plane through ``point`` [m] with unit ``normal`` into the box."""
        x, u = self._spheres(particles)
        g = sphere_plane(x, self.wall_radius(particles), point, normal)
        return dataclasses.replace(g, arm_i=g.arm_i + u)

    def unsupported(self, shape_id, shape):
        """Why these particles do not fit this family (None: they do)."""
        if np.any(np.asarray(shape_id) != CLUMP):
            return ("a clump engine takes clumps of its template only (ClumpGeometry.particles); "
                    "spheres and superquadrics need their own family's engine")
        return None


register_geometry("clump", ClumpGeometry)
