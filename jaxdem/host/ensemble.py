"""Ensembles: cases that share every array shape run together as one vmapped chunk.

Members may differ in anything that is an array of the same shape: the
material (surface energy, friction, restitution, ...), the gravity, the seed
and the insertion velocities (v_ad, v_vf); they must agree on what fixes shapes
and compiled code (particle count and shape, domain, force model, neighbour
settings, time step and chunking, insertion kind and factory, the walls' motions). ``batch_key``
says which; ``driver.run_batch`` runs such a batch (one ``jax.vmap`` of the
chunk with the neighbour rebuild decision shared across members, shared
neighbour capacities: the largest member's) with per-member output directories
identical in layout to ``jaxdem run``, and the same failure and resume rules.
"""
from __future__ import annotations

import json

from jaxdem.host.config import largest_d_max, stream_interval_of, time_step_of


def batch_key(case) -> str:
    """A string equal for cases that can share one vmapped run."""
    fixed = {s: case[s] for s in ("particles", "domain", "force_model", "neighbors", "floor", "lid")}
    fixed["run"] = {k: case["run"][k] for k in ("duration", "chunk_steps", "max_overlap_fraction", "precision")}
    fixed["dt"] = time_step_of(case)
    fixed["d_max"] = largest_d_max(case)
    fixed["species"] = [{k: v for k, v in t.items() if k != "material"} for t in case.get("species") or ()]
    ins = case["insertion"]
    fixed["insertion"] = {k: ins[k] for k in ("kind", "z_min", "z_max", "factory_center", "factory_height")}
    if ins["kind"] == "stream":
        fixed["interval"] = stream_interval_of(case)[0]
    return json.dumps(fixed, sort_keys=True, default=str)
