"""Ensembles: cases that share every array shape run together as one vmapped chunk.

Members may differ in anything that is an array of the same shape: the
material (surface energy, friction, restitution, ...), the gravity, the seed
and the insertion velocities (v_ad, v_vf); they must agree on what fixes shapes
and compiled code (particle count and shape, domain, force model, neighbour
settings, time step and chunking, insertion kind and factory). ``batch_key``
says which; ``run_ensemble`` runs a batch: one ``jax.vmap`` of the chunk with
the neighbour rebuild decision shared across members (``jaxdem._batch``), shared
neighbour capacities (the largest member's), and per-member output directories
identical in layout to ``jaxdem run``.
"""
from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.config import stream_interval_of, time_step_of, to_toml
from jaxdem.contact.force_model import interaction_range
from jaxdem.io import RunWriter, write_checkpoint, write_summary
from jaxdem.simulate import SimulationFailure
from jaxdem.step import STATUS_NEIGHBOR_OVERFLOW, STATUS_OK, STATUS_TEXT, make_step, run_chunk

AXIS = "ensemble"


def batch_key(case) -> str:
    """A string equal for cases that can share one vmapped run."""
    fixed = {s: case[s] for s in ("particles", "domain", "force_model", "neighbors")}
    fixed["run"] = {k: case["run"][k] for k in ("duration", "chunk_steps", "max_overlap_fraction")}
    fixed["dt"] = time_step_of(case)
    fixed["d_max"] = case["material"]["d_max"]
    ins = case["insertion"]
    fixed["insertion"] = {k: ins[k] for k in ("kind", "z_min", "z_max", "factory_center", "factory_height")}
    if ins["kind"] == "stream":
        fixed["interval"] = stream_interval_of(case)[0]
    return json.dumps(fixed, sort_keys=True, default=str)


def stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def unstack(tree, n):
    return [jax.tree.map(lambda x, k=k: x[k], tree) for k in range(n)]


def _capacities(s):
    nb = s.neighbors
    return nb.capacity, nb.cell_capacity, nb.near_capacity


def _equalise(sim_obj, states):
    """Give every member the largest member's neighbour capacities (a rebuild at the current state)."""
    for _ in range(4):
        caps = tuple(max(c) for c in zip(*(_capacities(s) for s in states)))
        if all(_capacities(s) == caps for s in states):
            return states
        states = [s if _capacities(s) == caps else sim_obj.reallocate(s, grow=1.0, at_least=caps) for s in states]
    raise RuntimeError("ensemble members did not settle on common neighbour capacities")


def run_ensemble(cases, out_dirs, progress=False):
    """Run cases with equal ``batch_key`` as one vmapped ensemble; return their summaries.

    Each member writes run.h5, checkpoint.h5, summary.json (and figures) to its out_dir.
    """
    from jaxdem.runner import initial_state_of, insert_batch, params_of, simulation_of, steps_of, stream_of, \
        summarize
    keys = {batch_key(c) for c in cases}
    if len(keys) != 1:
        raise ValueError("run_ensemble: the cases differ in shapes or compiled settings (see batch_key); "
                         "run them separately")
    b = len(cases)
    sim_obj = simulation_of(cases[0])
    reach = interaction_range(sim_obj.model, sim_obj.d_max)
    step = make_step(sim_obj.domain, sim_obj.model, sim_obj.neighbor_fns, sim_obj.max_overlap_fraction,
                     superquadric=sim_obj.superquadric, reach=reach, batch_axis=AXIS,
                     shape_exponent=sim_obj.shape_exponent)
    n_chunks, chunk = steps_of(cases[0])
    chunk_fn = jax.jit(jax.vmap(lambda s, p: run_chunk(step, s, p, chunk), axis_name=AXIS))
    params = [params_of(c) for c in cases]
    dt = float(params[0].dt)
    states = _equalise(sim_obj, [initial_state_of(c, sim_obj, p) for c, p in zip(cases, params)])
    tomls = [to_toml(c) for c in cases]
    writers = [RunWriter(o, t, dt) for o, t in zip(out_dirs, tomls)]
    snap_every = max(1, n_chunks // cases[0]["run"]["snapshots"]) if cases[0]["run"]["snapshots"] else None
    for w, s in zip(writers, states):
        w.record(s, dt)
        if snap_every:
            w.snapshot(s, dt)
    streams = [stream_of(c) for c in cases]
    batch_chunks = stream_interval_of(cases[0])[1] if streams[0] is not None else 0
    batched, prm = stack(states), stack(params)
    t0 = time.perf_counter()
    for k in range(n_chunks):
        if batch_chunks and k % batch_chunks == 0:
            members = [insert_batch(s, st, k * chunk * dt, c, sim_obj, p)
                       for s, st, c, p in zip(unstack(batched, b), streams, cases, params)]
            batched = stack(members)
        for _ in range(20):
            out = chunk_fn(batched, prm)
            status = np.asarray(out.status)
            if np.all(status == STATUS_OK):
                break
            members = unstack(batched, b)
            bad = np.nonzero((status != STATUS_OK) & (status != STATUS_NEIGHBOR_OVERFLOW))[0]
            if len(bad):
                m = int(bad[0])
                path = write_checkpoint(os.path.join(out_dirs[m], "checkpoint_failure.h5"), members[m], tomls[m])
                raw = unstack(out, b)[m]
                raise SimulationFailure(f"ensemble member {m} ({out_dirs[m]}): {STATUS_TEXT[int(status[m])]}",
                                        int(raw.failed_step), int(raw.failed_particle), members[m], path)
            full = np.asarray(out.neighbors.did_overflow)
            grown = [sim_obj.reallocate(s, grow_list=bool(f), grow_near=not f) if st == STATUS_NEIGHBOR_OVERFLOW
                     else s for s, st, f in zip(members, status, full)]
            batched = stack(_equalise(sim_obj, grown))
        else:
            raise RuntimeError("ensemble neighbour lists kept overflowing after 20 reallocations")
        batched = out
        members = unstack(batched, b)
        for w, s, o, t in zip(writers, members, out_dirs, tomls):
            w.record(s, dt)
            if snap_every and ((k + 1) % snap_every == 0 or k + 1 == n_chunks):
                w.snapshot(s, dt)
            if (k + 1) % cases[0]["run"]["checkpoint_every"] == 0 or k + 1 == n_chunks:
                write_checkpoint(os.path.join(o, "checkpoint.h5"), s, t)
        if progress:
            print(f"ensemble of {b}: chunk {k + 1}/{n_chunks}", flush=True)
    jax.block_until_ready(batched)
    wall = time.perf_counter() - t0
    summaries = []
    for c, s, o in zip(cases, unstack(batched, b), out_dirs):
        summ = summarize(c, s, dt, wall, n_chunks * chunk, sim_obj)
        summ["ensemble_size"] = b
        summ["ensemble_particle_steps_per_s"] = b * summ["particle_steps_per_s"]
        write_summary(o, summ)
        summaries.append(summ)
    return summaries
