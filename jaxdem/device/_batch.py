"""Ensemble runs under ``jax.vmap(..., axis_name=...)``: keep branch decisions shared.

Inside a vmapped step a ``lax.cond`` on a per-member predicate becomes a select that
runs both branches for every member (a neighbour rebuild on every step). Reducing
the predicate over the ensemble axis first (``any_over``) keeps it a real branch:
all members rebuild when one needs to, which is always allowed (a rebuild is exact).
"""
import jax


def any_over(flag, batch_axis):
    """``flag`` or-reduced over the named vmap axis (unchanged when batch_axis is None)."""
    return flag if batch_axis is None else jax.lax.pmax(flag, batch_axis)
