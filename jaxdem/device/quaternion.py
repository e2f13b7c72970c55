"""Quaternion and frame maths: unit quaternions (w, x, y, z) as orientations, rotation matrices body -> lab,
vectors and tensors between the body and lab frames, the Hamilton product, exp of a rotation vector and the
angle between two orientations. Written entry by entry (see small_vectors.py for why)."""
import jax.numpy as jnp

from jaxdem.device.small_vectors import dot, norm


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


def rotation_angle(q_from, q_to):
    """Angle [rad] of the rotation taking unit quaternion q_from to q_to:
    2 atan2(|vec(r)|, |w(r)|) for r = conj(q_from) q_to (accurate for small angles)."""
    r = quaternion_multiply(q_from * jnp.array([1.0, -1.0, -1.0, -1.0]), q_to)
    return 2.0 * jnp.arctan2(norm(r[..., 1:]), jnp.abs(r[..., 0]))
