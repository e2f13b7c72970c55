"""Compiled memory of one chunk per device: one device against the slab decomposition over D devices.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/decomposition_memory.py \
        [--particles 1000000] [--devices 4] [--case cases/paper/4_2_4_force_model_equivalence.toml]

Nothing of that size is allocated: the chunk is lowered for abstract arrays (``jax.ShapeDtypeStruct``)
and compiled, and XLA's ``memory_analysis`` gives each device's argument, output and temporary bytes.
The capacities are those a run of the case would allocate for ``--particles`` particles: pairs, cells and
superquadric buffer per particle as measured on a small bed of the case's particles (``--bed``, default:
the demo's settled column, run first if absent), with the engine's margins; the decomposition's per
device: owned N/D and the halo of two faces of a paper column (``--halo-per-face``, default from the
paper's N = 60 cross-section: (60 a)^2 x halo width x phi 0.3 / cube volume).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import NamedSharding, PartitionSpec as P  # noqa: E402

from jaxdem.device.shapes.superquadric import MidwayStats  # noqa: E402
from jaxdem.device.decomposition import SPACE, Capacities, SlabState, halo_width_of, slab_decomposition  # noqa: E402
from jaxdem.host.case_engine import build  # noqa: E402
from jaxdem.device.neighbors import NeighborList, capacity_bucket  # noqa: E402
from jaxdem.device.state import ParticleState  # noqa: E402
from jaxdem.device.step import SimState  # noqa: E402
from jaxdem.host.config import load_case  # noqa: E402
from jaxdem.host.initial_state import params_of  # noqa: E402


def abstract_sim(n, pairs, candidates, near, pair_state, lead=(), sharding=None):
    """A SimState of ShapeDtypeStructs: n particles, a list of ``pairs`` slots (leading axes ``lead``)."""
    f, i32, i64, b = jnp.float64, jnp.int32, jnp.int64, jnp.bool_

    def a(shape, dtype):
        return jax.ShapeDtypeStruct(lead + shape, dtype, sharding=sharding)
    p = ParticleState(position=a((n, 3), f), velocity=a((n, 3), f), orientation=a((n, 4), f),
                      angular_velocity=a((n, 3), f), force=a((n, 3), f), torque=a((n, 3), f), radius=a((n,), f),
                      mass=a((n,), f), inertia=a((n, 3), f), material_id=a((n,), i32), shape_id=a((n,), i32),
                      shape=a((n, 5), f), bounding_radius=a((n,), f), active=a((n,), b))
    nb = NeighborList(i=a((pairs,), i32), j=a((pairs,), i32), n_pairs=a((), i64), reference_position=a((n, 3), f),
                      reference_active=a((n,), b), did_overflow=a((), b), n_builds=a((), i64), capacity=pairs,
                      candidate_capacity=candidates, near_capacity=near)
    scalar = a((), i64)
    return SimState(particles=p, neighbors=nb, tangential=a((pairs, 3), f), pair_state=a((pairs, pair_state), f),
                    wall_tangential=a((n, 2, 3), f), step=scalar, contacts=scalar, wall_contacts=scalar,
                    max_overlap_ratio=a((), f), status=a((), i32), failed_step=scalar, failed_particle=scalar,
                    wall_force=a((2, 3), f), pair_stats=MidwayStats(iterations=scalar, failures=scalar, solved=scalar,
                                                                     near=scalar))


def measured_density(case_path, bed):
    """(pairs, near buffer, cell-search candidates) per particle of a settled bed of the case's particles."""
    from jaxdem.host.case_engine import build as build_engine
    from jaxdem.host.io import read_checkpoint
    state, _ = read_checkpoint(os.path.join(bed, "checkpoint.h5"))
    case = load_case(case_path)
    engine = build_engine(case)
    n = int(np.sum(np.asarray(state.particles.active)))
    nb = engine.neighbor_fns.allocate(state.particles.position, state.particles.active, 1.0)
    return int(nb.n_pairs) / n, int(state.neighbors.near_capacity) / max(state.neighbors.capacity, 1), nb.candidate_capacity / n


def memory(compiled):
    m = compiled.memory_analysis()
    return dict(argument_bytes=int(m.argument_size_in_bytes), output_bytes=int(m.output_size_in_bytes),
                temp_bytes=int(m.temp_size_in_bytes),
                total_bytes=int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
                                - m.alias_size_in_bytes))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=1_000_000)
    ap.add_argument("--devices", type=int, default=4)
    ap.add_argument("--case", default="cases/paper/4_2_4_force_model_equivalence.toml")
    ap.add_argument("--bed", default="demo_output", help="a finished run of cubes whose bed sets the pair density")
    ap.add_argument("--halo-per-face", type=int, default=None)
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args(argv)
    case = load_case(args.case)
    engine = build(case)
    params = params_of(case)
    pairs_pp, near_frac, cands_pp = measured_density(args.case, args.bed)
    f = engine.capacity_factor
    n = args.particles
    ps = engine.geometry.pair_state
    one = dict(pairs=capacity_bucket(math.ceil(n * pairs_pp * f)), candidates=capacity_bucket(math.ceil(n * cands_pp * f) + 16))
    one["near"] = capacity_bucket(math.ceil(one["pairs"] * near_frac)) if engine.geometry.buffered else 0
    a = case["particles"]["a"] * 2
    width = halo_width_of(engine)
    halo = args.halo_per_face or int(math.ceil((60 * a) ** 2 * width * 0.3 / a ** 3))
    d = args.devices
    L = capacity_bucket(math.ceil(n / d * 1.05) + 8)  # as SlabDecomposition._first_capacities
    H = capacity_bucket(math.ceil(halo * f) + 8)
    local_pairs = capacity_bucket(math.ceil((L + 2 * H) * pairs_pp * f) + 16)
    caps = Capacities(owned=L, halo=H, pairs=local_pairs,
                      candidates=capacity_bucket(math.ceil((L + 2 * H) * cands_pp * f) + 16),
                      near=capacity_bucket(math.ceil(local_pairs * near_frac) + 16) if one["near"] else 0)
    out = dict(particles=n, devices=d, pairs_per_particle=pairs_pp, near_fraction=near_frac,
               one_device_capacities=one, slab_capacities=caps.__dict__, halo_per_face=halo,
               halo_width_m=width, jax=jax.__version__, platform=jax.devices()[0].platform)
    single = engine.run_chunk.lower(abstract_sim(n, one["pairs"], one["candidates"], one["near"], ps), params,
                                    args.steps).compile()
    out["one_device"] = memory(single)
    print(json.dumps(out["one_device"]), flush=True)
    slabs = slab_decomposition(engine, jax.devices()[:d])
    sh = NamedSharding(slabs.mesh, P(SPACE))
    nl = L + 2 * H
    sim = abstract_sim(nl, caps.pairs, caps.candidates, caps.near, ps, lead=(d,), sharding=sh)
    a_ = lambda shape, dt: jax.ShapeDtypeStruct((d,) + shape, dt, sharding=sh)  # noqa: E731
    state = SlabState(sim=sim, gid=a_((nl,), jnp.int32), send=a_((2, H), jnp.int32), bounds=a_((2,), jnp.float64),
                      overflow=a_((3,), jnp.bool_), migrated=a_((), jnp.int64))
    chunk = slabs._program("chunk", caps, n, args.steps)
    out["per_device"] = memory(chunk.lower(state, params).compile())
    out["per_device_over_one_device"] = out["per_device"]["total_bytes"] / out["one_device"]["total_bytes"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
