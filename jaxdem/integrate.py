"""Time integration: velocity Verlet for translation and rotation.

Per step (as LAMMPS ``fix nve/sphere``):
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I;   x <- x + dt v;   q <- exp(dt omega / 2) q
    (forces and torques at the new positions, with the half-step velocities)
    v <- v + dt/2 F/m;   omega <- omega + dt/2 T/I.
For spheres I is isotropic and omega, T are in the lab frame.
"""
import jax.numpy as jnp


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
    angle2 = jnp.sum(rotation_vector**2, axis=-1, keepdims=True)
    small = angle2 < 1e-24
    angle = jnp.sqrt(jnp.where(small, 1.0, angle2))
    half = 0.5 * angle
    s = jnp.where(small, 0.5 - angle2 / 48.0, jnp.sin(half) / angle)
    w = jnp.where(small, 1.0 - angle2 / 8.0, jnp.cos(half))
    return jnp.concatenate([w, s * rotation_vector], axis=-1)


def rotate_orientation(q, omega_lab, dt):
    """q <- exp(dt omega/2) q, renormalised (omega in the lab frame)."""
    q = quaternion_multiply(rotation_quaternion(omega_lab * dt), q)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def half_kick(velocity, force, mass, dt, active):
    """v + dt/2 F/m for active particles [m/s]."""
    return jnp.where(active[:, None], velocity + 0.5 * dt * force / mass[:, None], velocity)


def half_kick_rotation_isotropic(omega, torque, inertia, dt, active):
    """omega + dt/2 T/I for an isotropic body (I = inertia[:, 0]) [rad/s]."""
    return jnp.where(active[:, None], omega + 0.5 * dt * torque / inertia[:, :1], omega)


def drift(position, velocity, dt, active):
    """x + dt v for active particles [m]."""
    return jnp.where(active[:, None], position + dt * velocity, position)
