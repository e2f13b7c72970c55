"""Superquadric particles (paper Eq. 4):

    f(X) = (|X/a|^n2 + |Y/b|^n2)^(n1/n2) + |Z/c|^n1 - 1      (body frame, surface f = 0)

For contact detection we use the degree-one homogeneous form
h(X) = (f(X) + 1)^(1/n1), with h = 1 on the surface and h(t X) = t h(X): it
grows like a distance, which keeps Newton's method well behaved for blocky
shapes (n = 8) where f itself is flat inside and steep outside.

Volume and inertia in closed form (Jaklic, Leonardis & Solina 2000) with
eps1 = 2/n1 (z), eps2 = 2/n2 (x-y), B the beta function:
    V    = 2 a b c eps1 eps2 B(eps1/2 + 1, eps1) B(eps2/2, eps2/2)
    I_xx = rho a b c eps1 eps2 / 2 (b^2 B(3eps2/2, eps2/2) B(eps1/2, 2eps1+1)
                                    + 4 c^2 B(eps2/2, eps2/2+1) B(3eps1/2, eps1+1))
    I_yy = the same with a^2 for b^2
    I_zz = rho a b c eps1 eps2 / 2 (a^2 + b^2) B(3eps2/2, eps2/2) B(eps1/2, 2eps1+1)
"""
import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

TINY = 1e-100  # floor for |x| in powers |x|^(n-2): finite values and derivatives at x = 0


def _beta(x, y):
    return jnp.exp(gammaln(x) + gammaln(y) - gammaln(x + y))


def superquadric_volume(a, b, c, n1, n2):
    """V [m^3] of the superquadric with half-axes a, b, c [m] and blockiness n1, n2."""
    e1, e2 = 2.0 / n1, 2.0 / n2
    return 2.0 * a * b * c * e1 * e2 * _beta(e1 / 2.0 + 1.0, e1) * _beta(e2 / 2.0, e2 / 2.0)


def superquadric_inertia(a, b, c, n1, n2, density):
    """Principal moments (I_xx, I_yy, I_zz) [kg m^2] about the body axes."""
    e1, e2 = 2.0 / n1, 2.0 / n2
    k = 0.5 * density * a * b * c * e1 * e2
    t1 = _beta(1.5 * e2, 0.5 * e2) * _beta(0.5 * e1, 2.0 * e1 + 1.0)
    t2 = 4.0 * c**2 * _beta(0.5 * e2, 0.5 * e2 + 1.0) * _beta(1.5 * e1, e1 + 1.0)
    return jnp.stack([k * (b**2 * t1 + t2), k * (a**2 * t1 + t2), k * (a**2 + b**2) * t1], axis=-1)


def volume_equivalent_radius(a, b, c, n1, n2):
    """r with 4/3 pi r^3 = V [m] (1.82 um for the paper's cube: a = b = c = 1.5 um, n = 8)."""
    return (3.0 * superquadric_volume(a, b, c, n1, n2) / (4.0 * jnp.pi)) ** (1.0 / 3.0)


def bounding_radius(a, b, c, n1, n2):
    """Radius of a centred sphere enclosing the superquadric [m].

    Exact for a = b = c (the farthest point lies on the body diagonal: 2.26 um for the
    paper's cube); otherwise the enclosing box's half-diagonal sqrt(a^2 + b^2 + c^2).
    """
    t = (2.0 ** (n1 / n2) + 1.0) ** (-1.0 / n1)  # X = Y = Z = t a on the surface
    equal = jnp.sqrt(3.0) * t * a
    return jnp.where((a == b) & (b == c), equal, jnp.sqrt(a**2 + b**2 + c**2))


def _safe_abs(x):
    return jnp.maximum(jnp.abs(x), TINY)


def _powers(X, shape):
    """Shared powers: |x/a|^n2, |y/b|^n2, |z/c|^n1 from one log each (pow is the costly op)."""
    a, b, c, n1, n2 = (shape[..., k] for k in range(5))
    xa, yb, zc = X[..., 0] / a, X[..., 1] / b, X[..., 2] / c
    px, py, pz = _safe_abs(xa), _safe_abs(yb), _safe_abs(zc)
    # |x/a|^(n2-2) etc. (no division: derivatives stay finite at x = 0)
    qx, qy, qz = jnp.exp((n2 - 2.0) * jnp.log(px)), jnp.exp((n2 - 2.0) * jnp.log(py)), jnp.exp((n1 - 2.0) * jnp.log(pz))
    return (a, b, c, n1, n2), (xa, yb, zc), (qx, qy, qz), (qx * px * px, qy * py * py, qz * pz * pz)


def _powers_even(X, shape, n):
    """The powers of ``_powers`` for n1 = n2 = n, an even integer (static): multiplications only."""
    a, b, c = shape[..., 0], shape[..., 1], shape[..., 2]
    xa, yb, zc = X[..., 0] / a, X[..., 1] / b, X[..., 2] / c
    qx, qy, qz = xa ** (n - 2), yb ** (n - 2), zc ** (n - 2)  # integer powers (= |x/a|^(n-2), n even)
    return (a, b, c), (xa, yb, zc), (qx, qy, qz), (qx * xa * xa, qy * yb * yb, qz * zc * zc)


def _even_terms(X, shape, n):
    """h, dh/dX and the shared terms for n1 = n2 = n even (static): with xi = X / (a, b, c),
    w = sum xi^n, s = w^(1/n - 1), u = xi^(n-1) / (a, b, c): h = s w, g = s u.
    Returns (h, g, w, s, u, xi^(n-2), (a, b, c))."""
    if not (isinstance(n, int) and n >= 2 and n % 2 == 0):
        raise ValueError(f"exponent = {n!r} is not allowed: the fast path needs n1 = n2 = an even integer >= 2 "
                         "(or exponent=None for any n1, n2 >= 2)")
    (a, b, c), (xa, yb, zc), (qx, qy, qz), (ex, ey, ez) = _powers_even(X, shape, n)
    w = jnp.maximum(ex + ey + ez, 1e-300)
    s = w ** (1.0 / n - 1.0)
    axes = jnp.stack([a, b, c], -1)
    u = jnp.stack([xa * qx, yb * qy, zc * qz], -1) / axes
    return s * w, s[..., None] * u, w, s, u, jnp.stack([qx, qy, qz], -1), axes


def inside_outside(X, shape, exponent=None):
    """h(X) = (f(X) + 1)^(1/n1) [-] for body-frame points X (..., 3); shape = (a, b, c, n1, n2).

    exponent (static): n when every shape here has n1 = n2 = n, an even integer; then
    h = (x^n + y^n + z^n)^(1/n) (scaled coordinates) with integer powers, one pow instead of
    about ten logs and exps. The caller guarantees that shape's n1, n2 equal it.
    """
    if exponent is not None:
        return _even_terms(X, shape, exponent)[0]
    (a, b, c, n1, n2), _, _, (ex, ey, ez) = _powers(X, shape)
    u = ex + ey
    w = jnp.exp((n1 / n2) * jnp.log(u)) + ez
    return jnp.exp(jnp.log(w) / n1)


def inside_outside_gradient(X, shape, exponent=None):
    """dh/dX (..., 3) in closed form: with u = |x/a|^n2 + |y/b|^n2, w = u^(n1/n2) + |z/c|^n1,
    dh/dx = w^(1/n1 - 1) u^(n1/n2 - 1) sgn(x)|x/a|^(n2-1) / a (same for y with b) and
    dh/dz = w^(1/n1 - 1) sgn(z)|z/c|^(n1-1) / c. exponent: as in ``inside_outside``
    (then u^(n1/n2 - 1) = 1 and w^(1/n - 1) is the only pow)."""
    if exponent is not None:
        return _even_terms(X, shape, exponent)[1]
    (a, b, c, n1, n2), (xa, yb, zc), (qx, qy, qz), (ex, ey, ez) = _powers(X, shape)
    log_u = jnp.log(ex + ey)
    w = jnp.exp((n1 / n2) * log_u) + ez
    log_w = jnp.log(w)
    s = jnp.exp((1.0 / n1 - 1.0) * log_w)  # w^(1/n1 - 1)
    g_xy = s * jnp.exp((n1 / n2 - 1.0) * log_u)
    gx = g_xy * xa * qx / a  # sgn(x)|x/a|^(n2-1) = (x/a)|x/a|^(n2-2)
    gy = g_xy * yb * qy / b
    gz = s * zc * qz / c
    return jnp.stack([gx, gy, gz], axis=-1)


def inside_outside_hessian(X, shape, exponent=None):
    """d^2h/dX^2 (..., 3, 3): forward-mode derivative of the closed-form gradient
    (three tangent evaluations, fused by XLA; as fast here as writing it out)."""
    g = lambda x, s: inside_outside_gradient(x, s, exponent)  # noqa: E731
    flat = X.reshape(-1, 3)
    sh = jnp.broadcast_to(shape, X.shape[:-1] + (5,)).reshape(-1, 5)
    H = jax.vmap(jax.jacfwd(g))(flat, sh)
    return H.reshape(X.shape + (3,))


def inside_outside_value_and_gradient(X, shape, exponent=None):
    """(h, dh/dX) from one evaluation of the powers (see ``inside_outside_derivatives``)."""
    if exponent is None:
        return inside_outside(X, shape), inside_outside_gradient(X, shape)
    return _even_terms(X, shape, exponent)[:2]


def inside_outside_derivatives(X, shape, exponent=None):
    """(h, dh/dX, d^2h/dX^2) at body-frame points X, sharing one evaluation of the powers.

    For exponent = n (n1 = n2 = n even, static), with xi = X / (a, b, c), w = sum xi^n,
    u = xi^(n-1) / (a, b, c):  h = w^(1/n),  g = w^(1/n - 1) u,
    H = (n - 1) [diag(w^(1/n - 1) xi^(n-2) / (a, b, c)^2) - w^(1/n - 2) u u^T]  (closed form).
    Otherwise the three separate functions (the Hessian by forward-mode autodiff).
    """
    if exponent is None:
        return (inside_outside(X, shape), inside_outside_gradient(X, shape),
                inside_outside_hessian(X, shape))
    h, g, w, s, u, q, axes = _even_terms(X, shape, exponent)
    diag = s[..., None] * q / axes**2
    H = (exponent - 1.0) * (diag[..., :, None] * jnp.eye(3) - (s / w)[..., None, None] * u[..., :, None] * u[..., None, :])
    return h, g, H


def support_point(d, shape):
    """Body-frame surface point farthest along the unit body-frame direction d (closed form).

    With A = (a|d_x|)^(n2/(n2-1)) + (b|d_y|)^(n2/(n2-1)) and
    q = [A^(n1/n2) + (A^(n1/n2-1) c|d_z|)^(n1/(n1-1))]^(-1/n1):
    x = sgn(d_x) a (a|d_x|)^(1/(n2-1)) q, y likewise, z = sgn(d_z) c q (A^(n1/n2-1) c|d_z|)^(1/(n1-1)).
    """
    a, b, c, n1, n2 = (shape[..., k] for k in range(5))
    ax, by, cz = _safe_abs(a * d[..., 0]), _safe_abs(b * d[..., 1]), _safe_abs(c * d[..., 2])
    A = jnp.maximum(ax ** (n2 / (n2 - 1.0)) + by ** (n2 / (n2 - 1.0)), TINY)
    Z = A ** (n1 / n2 - 1.0) * cz
    q = (A ** (n1 / n2) + Z ** (n1 / (n1 - 1.0))) ** (-1.0 / n1)
    x = jnp.sign(d[..., 0]) * a * ax ** (1.0 / (n2 - 1.0)) * q
    y = jnp.sign(d[..., 1]) * b * by ** (1.0 / (n2 - 1.0)) * q
    z = jnp.sign(d[..., 2]) * c * q * Z ** (1.0 / (n1 - 1.0))
    return jnp.stack([x, y, z], axis=-1)
