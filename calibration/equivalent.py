"""Equivalent surface energy: gamma' such that model B's well is as deep as model A's at gamma.

    W_target(gamma') = W_source(gamma)          (paper §3: 0.0004 -> 0.00105, 0.004 -> 0.0105)

Solved by Newton's method in x = ln gamma' with jax.grad, wrapped in
``jax.lax.custom_root`` so derivatives of gamma' with respect to gamma, E, nu,
r, D_min, ... follow by implicit differentiation (d gamma'/d p =
-(dR/dp)/(dR/d gamma')). Batched over gammas with vmap.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from calibration.pair_potential import MODELS, equilibrium_overlap, pair_system, well_depth
from jaxdem.device._pytree import replace
from jaxdem.device.materials import Material

PAPER_RATIO = 2.6  # the paper's rounded factor, used only as Newton's first guess
NEWTON_STEPS = 40
TOLERANCE = 1e-12  # relative residual of the well depths


class CalibrationError(RuntimeError):
    """No equilibrium, or the equivalent-energy solve did not converge."""


def _solve_log_gamma(gamma, material: Material, radius, source, target):
    """ln gamma' (differentiable by implicit differentiation) and the final relative residual."""
    w_src = well_depth(source, pair_system(material, radius, gamma=gamma))

    def residual(x):
        w = well_depth(target, pair_system(material, radius, gamma=jnp.exp(x)))
        return jnp.log(w) - jnp.log(w_src)

    def newton(f, x0):
        df = jax.grad(f)

        def body(_, x):
            return x - f(x) / df(x)

        return jax.lax.fori_loop(0, NEWTON_STEPS, body, x0)

    guess = jnp.log(gamma) + (jnp.log(PAPER_RATIO) if target == "jkr" else -jnp.log(PAPER_RATIO))
    x = jax.lax.custom_root(residual, guess, newton, lambda g, y: y / g(1.0))
    return x, residual(x)


def equivalent_surface_energy(gamma, material: Material | None = None, radius=1.82e-6, source="jkr+vdw",
                              target="jkr", check=True):
    """gamma' [J/m^2] of ``target`` equivalent to ``gamma`` of ``source`` (arrays vmap over gamma).

    radius: the volume-equivalent radius of the particles [m] (both the same).
    Differentiable in gamma, the material's fields and radius. With check=True
    (host only, not under jit) raises CalibrationError if the solve did not converge.
    """
    material = material or Material()
    for name, m in (("source", source), ("target", target)):
        if m not in MODELS:
            raise CalibrationError(f"{name} = {m!r} is not allowed: a model with an adhesive well, one of {MODELS}")
    if source == target:
        return jnp.asarray(gamma, dtype=jnp.float64)
    g = jnp.asarray(gamma, dtype=jnp.float64)
    if check and not isinstance(g, jax.core.Tracer):
        gv = np.atleast_1d(np.asarray(g))
        if np.any(gv < 0) or not np.all(np.isfinite(gv)):
            raise CalibrationError(f"gamma = {gv.tolist()} is not allowed: must be finite and >= 0 J/m^2")
    safe = jnp.where(g > 0, g, 1.0)
    solve = lambda gg: _solve_log_gamma(gg, material, radius, source, target)  # noqa: E731
    x, res = jnp.vectorize(solve)(safe)
    out = jnp.where(g > 0, jnp.exp(x), 0.0)  # cohesionless maps to cohesionless (Table 3)
    if check and not isinstance(out, jax.core.Tracer):
        bad = np.atleast_1d(~(np.abs(np.asarray(res)) < 1e-9) & (np.asarray(g) > 0))
        if np.any(bad):
            raise CalibrationError(
                f"equivalent surface energy did not converge for gamma = {np.atleast_1d(np.asarray(g))[bad].tolist()} "
                f"(residual {np.atleast_1d(np.asarray(res))[bad].tolist()} after {NEWTON_STEPS} Newton steps)")
    return out


GAMMA_ZERO_NOTE = ("gamma = 0: no adhesion and no potential well in either model, so the equivalent surface "
                   "energy is 0 (cohesionless maps to cohesionless) and the ratio is undefined")
SMALL_OVERLAP_LIMIT = 0.1  # equilibrium overlap / radius beyond which the small-overlap theory is stretched


def overlap_warnings(rows, radius, limit=SMALL_OVERLAP_LIMIT):
    """Warnings for rows whose equilibrium overlap exceeds ``limit`` x the particle radius: JKR and
    Hertz assume delta << r (contact radius small against r), which does not hold there."""
    out = []
    for row in rows:
        for side, gamma_key in (("source", "gamma_source"), ("equivalent", "gamma_equivalent")):
            d = row[f"equilibrium_overlap_{side}_m"]
            if d > limit * radius:
                out.append(f"warning: gamma = {row[gamma_key]:g} J/m^2 ({side}): the equilibrium overlap {d:.3g} m is "
                           f"{d / radius:.2f} of the radius r = {radius:g} m (> {limit:g} r); the small-overlap contact "
                           "theory (JKR, Hertz) does not hold there, so neither does this equivalence")
    return out


def equivalence_table(gammas, material: Material | None = None, radius=1.82e-6, source="jkr+vdw", target="jkr"):
    """Rows like the paper's Table 3, with well depths and equilibrium overlaps."""
    material = material or Material()
    g = jnp.asarray(gammas, dtype=jnp.float64)
    ge = equivalent_surface_energy(g, material, radius, source, target)
    rows = []
    for gs, gt in zip(np.atleast_1d(np.asarray(g)), np.atleast_1d(np.asarray(ge))):
        s_src = pair_system(material, radius, gamma=gs)
        s_tgt = pair_system(material, radius, gamma=gt)
        pos = gs > 0
        rows.append({
            "gamma_source": float(gs), "gamma_equivalent": float(gt),
            "ratio": float(gt / gs) if pos else None,
            "note": None if pos else GAMMA_ZERO_NOTE,
            "well_depth_source_J": float(well_depth(source, s_src)) if pos else 0.0,
            "well_depth_equivalent_J": float(well_depth(target, s_tgt)) if pos else 0.0,
            "equilibrium_overlap_source_m": float(equilibrium_overlap(source, s_src)) if pos else 0.0,
            "equilibrium_overlap_equivalent_m": float(equilibrium_overlap(target, s_tgt)) if pos else 0.0,
        })
    return rows


def material_with(material: Material, **changes) -> Material:
    """A copy of the material with the given fields changed (a Material is frozen)."""
    return replace(material, **changes)
