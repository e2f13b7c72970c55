"""Time integration: velocity Verlet for translation and rotation.

Per step (as LAMMPS ``fix nve/sphere``):
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I;   x <- x + dt v;   q <- exp(dt omega / 2) q
    (forces and torques at the new positions, with the half-step velocities)
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I.
For spheres I is isotropic and omega, T are in the lab frame.
"""
import jax.numpy as jnp

from jaxdem.small_vectors import dot, norm


def quaternion_to_matrix(q):
    """Rotation matrix (..., 3, 3) of unit quaternions (w, x, y, z), body -> lab."""
    w, x, y, z = (q[..., k] for k in range(4))
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def body_to_lab(R, v):
    """R v for rotation matrices R (..., 3, 3) and vectors v (..., 3), entry by entry (XLA's
    batched 3 x 3 dot products on the CPU cost several times more than these fused products)."""
    return jnp.stack([R[..., r, 0] * v[..., 0] + R[..., r, 1] * v[..., 1] + R[..., r, 2] * v[..., 2]
                      for r in range(3)], -1)


def lab_to_body(R, v):
    """R^T v (see ``body_to_lab``)."""
    return jnp.stack([R[..., 0, c] * v[..., 0] + R[..., 1, c] * v[..., 1] + R[..., 2, c] * v[..., 2]
                      for c in range(3)], -1)


def tensor_body_to_lab(R, H):
    """R H R^T for rank-2 tensors H (..., 3, 3) given in the body frame."""
    RH = [[sum(R[..., r, k] * H[..., k, c] for k in range(3)) for c in range(3)] for r in range(3)]
    return jnp.stack([jnp.stack([sum(RH[r][k] * R[..., c, k] for k in range(3)) for c in range(3)], -1)
                      for r in range(3)], -2)


def quaternion_multiply(p, q):
    """Hamilton product p q of (w, x, y, z) quaternions."""
    pw, px, py, pz = jnp.moveaxis(p, -1, 0)
    qw, qx, qy, qz = jnp.moveaxis(q, -1, 0)
    return jnp.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def rotation_quaternion(rotation_vector):
    """exp of a rotation vector theta (axis * angle) [rad] as a unit quaternion."""
    angle2 = dot(rotation_vector, rotation_vector)[..., None]
    small = angle2 < 1e-24
    angle = jnp.sqrt(jnp.where(small, 1.0, angle2))
    half = 0.5 * angle
    s = jnp.where(small, 0.5 - angle2 / 48.0, jnp.sin(half) / angle)
    w = jnp.where(small, 1.0 - angle2 / 8.0, jnp.cos(half))
    return jnp.concatenate([w, s * rotation_vector], axis=-1)


def rotate_orientation(q, omega_lab, dt):
    """q <- exp(dt omega/2) q, renormalised (omega in the lab frame)."""
    q = quaternion_multiply(rotation_quaternion(omega_lab * dt), q)
    return q / norm(q)[..., None]


def rotation_angle(q_from, q_to):
    """Angle [rad] of the rotation taking unit quaternion q_from to q_to:
    2 atan2(|vec(r)|, |w(r)|) for r = conj(q_from) q_to (accurate for small angles)."""
    r = quaternion_multiply(q_from * jnp.array([1.0, -1.0, -1.0, -1.0]), q_to)
    return 2.0 * jnp.arctan2(norm(r[..., 1:]), jnp.abs(r[..., 0]))


def surface_motion_bound(displacement, q_from, q_to, bounding_radius):
    """Largest distance any surface point of a rigid body can have moved [m]: |displacement|
    of the centre plus theta R_b for a rotation by theta (a point at distance <= R_b from the
    centre moves 2 sin(theta/2) r <= theta R_b)."""
    return norm(displacement) + rotation_angle(q_from, q_to) * bounding_radius


def half_kick(velocity, force, mass, dt, active):
    """v + dt/2 F/m for active particles [m/s]."""
    return jnp.where(active[:, None], velocity + 0.5 * dt * force / mass[:, None], velocity)


def half_kick_rotation_isotropic(omega, torque, inertia, dt, active):
    """omega + dt/2 T/I for an isotropic body (I = inertia[:, 0]) [rad/s]."""
    return jnp.where(active[:, None], omega + 0.5 * dt * torque / inertia[:, :1], omega)


def drift(position, velocity, dt, active):
    """x + dt v for active particles [m]."""
    return jnp.where(active[:, None], position + dt * velocity, position)


def _axis_quaternion(k, angle):
    """Quaternion of a rotation by angle [rad] about body axis k (..., 4)."""
    half = 0.5 * angle
    comps = [jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.zeros_like(half)]
    comps[1 + k] = jnp.sin(half)
    return jnp.stack(comps, axis=-1)


def _rotate_about_axis(L, k, angle):
    """Rotate body-frame vectors L (..., 3) by -angle about axis k (the body sees L turn back)."""
    i, j = (k + 1) % 3, (k + 2) % 3
    c, s = jnp.cos(angle), jnp.sin(angle)
    li, lj = L[..., i], L[..., j]
    out = [None, None, None]
    out[k] = L[..., k]
    out[i] = c * li + s * lj
    out[j] = -s * li + c * lj
    return jnp.stack(out, axis=-1)


def free_rotation(q, L_body, inertia, dt):
    """Torque-free rigid-body rotation over dt by the symmetric splitting of
    Dullweber, Leimkuhler & McLachlan (1997): rotations about the body axes
    x (dt/2), y (dt/2), z (dt), y (dt/2), x (dt/2). Each sub-step is an exact flow of
    T_k = L_k^2 / (2 I_k): symplectic, time-reversible, conserves |L| and the lab-frame
    angular momentum exactly and the energy to O(dt^2) without drift.
    """
    for k, h in ((0, 0.5), (1, 0.5), (2, 1.0), (1, 0.5), (0, 0.5)):
        angle = h * dt * L_body[..., k] / inertia[..., k]
        L_body = _rotate_about_axis(L_body, k, angle)
        q = quaternion_multiply(q, _axis_quaternion(k, angle))
    return q / norm(q)[..., None], L_body


def rotation_step_rigid(q, omega_lab, torque_lab, inertia, dt, active, rotation_matrix):
    """Half kick of the body-frame angular momentum with the lab torque, then free rotation.

    Returns (q, omega_lab) after dt/2 kick + dt rotation (the closing half kick is
    ``half_kick_rigid`` with the new torque).
    """
    R = rotation_matrix(q)
    L_body = inertia * lab_to_body(R, omega_lab) + 0.5 * dt * lab_to_body(R, torque_lab)
    q_new, L_body = free_rotation(q, L_body, inertia, dt)
    omega_new = body_to_lab(rotation_matrix(q_new), L_body / inertia)
    return jnp.where(active[:, None], q_new, q), jnp.where(active[:, None], omega_new, omega_lab)


def half_kick_rigid(q, omega_lab, torque_lab, inertia, dt, active, rotation_matrix):
    """omega after L_body <- L_body + dt/2 R^T T (general inertia tensor, principal axes)."""
    R = rotation_matrix(q)
    L_body = inertia * lab_to_body(R, omega_lab) + 0.5 * dt * lab_to_body(R, torque_lab)
    omega_new = body_to_lab(R, L_body / inertia)
    return jnp.where(active[:, None], omega_new, omega_lab)
