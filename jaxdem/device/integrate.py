"""Time integration: velocity Verlet for translation and rotation.

Per step (as LAMMPS ``fix nve/sphere``):
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I;   x <- x + dt v;   q <- exp(dt omega / 2) q
    (forces and torques at the new positions, with the half-step velocities)
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I.
For spheres I is isotropic and omega, T are in the lab frame.
"""
import jax.numpy as jnp

from jaxdem.device.quaternion import body_to_lab, lab_to_body, quaternion_multiply, rotation_angle, rotation_quaternion
from jaxdem.device.small_vectors import norm


def rotate_orientation(q, omega_lab, dt):
    """q <- exp(dt omega/2) q, renormalised (omega in the lab frame)."""
    q = quaternion_multiply(rotation_quaternion(omega_lab * dt), q)
    return q / norm(q)[..., None]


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
