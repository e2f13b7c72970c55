"""The equivalent surface energy across a size distribution: one gamma' per pair of size classes, and one
value chosen for the distribution with its spread.

A pair's well depth depends on its effective radius R* = r_a r_b / (r_a + r_b) (and E*, gamma, D_min): the
pair of classes a, b has the equivalent energy of two equal spheres of radius 2 R*
(``equivalent.equivalent_surface_energy``). Van der Waals adds a share of the well that does not scale like
JKR's with R*, so gamma' differs between pair classes; one JKR-only surface energy cannot match them all.

The sizes (volume-equivalent diameters) are binned into ``classes`` classes of equal width in ln d; each
class is represented by the geometric mean size of its particles. The value chosen for the distribution
is the weighted geometric mean of the classes' gamma', weighted by how often each pair of classes touches:
counted in a bed (a run's last snapshot: bounding spheres within the bed's contact tolerance), or, without
a run, estimated for a random bed as n_a n_b (r_a + r_b)^2 (the pairs of the two classes, n_a^2 / 2 within one,
times the area of the shell where one's centre touches the other). The spread: the weighted standard deviation of ln gamma' and the
smallest and largest class value.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from calibration.equivalent import CalibrationError, _solve_log_gamma


_solve_at_radii = jax.jit(jax.vmap(_solve_log_gamma, in_axes=(None, None, 0, None, None)), static_argnums=(3, 4))


def equivalent_at_radii(gamma, material, radii, source="jkr+vdw", target="jkr"):
    """gamma' [J/m^2] for equal-sphere pairs of each of ``radii`` [m] (one vmapped solve); CalibrationError
    where the solve did not converge."""
    if gamma == 0 or source == target:
        return np.full(len(radii), float(gamma))
    x, res = _solve_at_radii(jnp.asarray(gamma, jnp.float64), material, jnp.asarray(radii, jnp.float64), source,
                             target)
    bad = ~(np.abs(np.asarray(res)) < 1e-9)
    if np.any(bad):
        raise CalibrationError(f"equivalent surface energy did not converge at gamma = {gamma:g} for pair radii "
                               f"{np.asarray(radii)[bad].tolist()} (residual {np.asarray(res)[bad].tolist()})")
    return np.exp(np.asarray(x))


def size_classes(sizes, classes=6):
    """(edges (classes + 1,), class index of each size, representative size of each class [m]) of sizes [m]
    binned into ``classes`` equal widths in ln d (empty classes keep their geometric centre)."""
    d = np.asarray(sizes, np.float64)
    lo, hi = float(d.min()), float(d.max())
    if hi <= lo * (1 + 1e-12):
        return np.array([lo, hi]), np.zeros(len(d), int), np.array([lo])
    edges = np.exp(np.linspace(np.log(lo), np.log(hi), classes + 1))
    k = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, classes - 1)
    rep = np.array([np.exp(np.mean(np.log(d[k == c]))) if np.any(k == c) else np.sqrt(edges[c] * edges[c + 1])
                    for c in range(classes)])
    return edges, k, rep


def contact_weights_random(index, rep, classes):
    """W[a, b] (a <= b) of a random bed: n_a n_b (r_a + r_b)^2 (n_a^2 / 2 (2 r_a)^2 for a = b), normalised."""
    n = np.bincount(index, minlength=classes).astype(np.float64)
    r = 0.5 * rep
    w = np.outer(n, n) * (r[:, None] + r[None, :]) ** 2
    w = np.triu(w + w.T - np.diag(np.diag(w)))  # a pair (a, b) and (b, a) counted once
    return w / w.sum()


def contact_weights_counted(pairs, index, classes):
    """W[a, b] (a <= b) from touching pairs (i, j) of a bed (the class indices of their particles)."""
    w = np.zeros((classes, classes))
    a, b = index[pairs[:, 0]], index[pairs[:, 1]]
    np.add.at(w, (np.minimum(a, b), np.maximum(a, b)), 1.0)
    if w.sum() == 0:
        raise ValueError("the bed has no touching pairs to weigh the size classes by")
    return w / w.sum()


def equivalent_over_sizes(gamma, material, sizes, classes=6, weights=None, pairs=None, source="jkr+vdw",
                          target="jkr") -> dict:
    """The per-class-pair equivalent surface energies for particles of ``sizes`` [m] (volume-equivalent
    diameters) and the value chosen for the distribution. pairs: (P, 2) touching pairs of a bed (indices
    into sizes) to weigh the classes by; None: the random-bed estimate (module docstring)."""
    edges, index, rep = size_classes(sizes, classes)
    k = len(rep)
    w = contact_weights_counted(np.asarray(pairs), index, k) if pairs is not None else contact_weights_random(
        index, rep, k)
    a, b = np.nonzero(np.triu(np.ones((k, k))))
    r_a, r_b = 0.5 * rep[a], 0.5 * rep[b]
    r_star = r_a * r_b / (r_a + r_b)
    g_eq = equivalent_at_radii(gamma, material, 2.0 * r_star, source, target)
    weight = w[a, b]
    used = weight > 0
    ln = np.log(g_eq[used])
    mean = float(np.sum(weight[used] * ln) / np.sum(weight[used]))
    sd = float(np.sqrt(np.sum(weight[used] * (ln - mean) ** 2) / np.sum(weight[used])))
    rows = [{"class_a": int(i), "class_b": int(j), "d_a_m": float(rep[i]), "d_b_m": float(rep[j]),
             "r_star_m": float(rs), "weight": float(wt), "gamma_equivalent": float(g), "ratio": float(g / gamma)}
            for i, j, rs, wt, g in zip(a, b, r_star, weight, g_eq)]
    return {"gamma_source": float(gamma), "source": source, "target": target, "class_edges_m": edges.tolist(),
            "class_counts": np.bincount(index, minlength=k).tolist(), "weighted_by": "bed contacts" if pairs is not None
            else "random bed estimate n_a n_b (r_a + r_b)^2", "pairs": rows,
            "gamma_equivalent_chosen": float(np.exp(mean)), "ratio_chosen": float(np.exp(mean) / gamma),
            "ln_gamma_weighted_sd": sd, "gamma_equivalent_range": [float(g_eq[used].min()), float(g_eq[used].max())]}
