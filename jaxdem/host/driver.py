"""The host loop: a batch of B >= 1 members of one compiled step, chunk after chunk.

``run_batch(cases, out_dirs)`` is the one loop behind ``jaxdem run`` (B = 1),
``jaxdem sweep`` (one batch per group of members that share shapes,
``ensemble.batch_key``) and ``--resume`` of both. Per chunk, for every member:

    stream insertion (if due) -> one jitted lax.scan chunk (B = 1: the step as it
    is; B > 1: jax.vmap of it, neighbour rebuilds shared) -> on neighbour overflow:
    larger capacities, the chunk redone -> time-series row, snapshot, checkpoint.

Failures are the same for every B: a blown-up member writes its last good state
to ``checkpoint_failure.h5`` (``failed_step``, ``failed_particle``, ``reason``)
and raises ``SimulationFailure``; a stream batch that cannot be placed writes the
state before it and raises ``InsertionError``; Ctrl-C writes every member's
checkpoint at the last completed chunk and raises ``RunInterrupted``. The driver
writes run.h5 and the checkpoints and returns the members' summaries; the post-run
report (``report.report_run``: the bed, summary.json, analysis.json, figures) is the
caller's.
"""
from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import jaxdem
from jaxdem.device.decomposition import slab_decomposition
from jaxdem.device.engine import SimulationFailure, advance, forces_by_chunk, member_devices, stack
from jaxdem.host.case_engine import build, domain_of, geometry_of
from jaxdem.device.state import kinetic_energy
from jaxdem.device.step import SimState
from jaxdem.host import interrupts
from jaxdem.host.compilation import compile_log
from jaxdem.host.config import check_resume, stored_case, stream_interval_of, to_toml
from jaxdem.host.ensemble import batch_key
from jaxdem.host.initial_state import initial_state_of, insert_batch, params_of, steps_of, stream_of
from jaxdem.host.insertion import InsertionError
from jaxdem.host.io import (RunFileError, RunWriter, UnwrittenRun, checkpoint_info, read_checkpoint, read_json,
                            write_checkpoint)
from jaxdem.host.tapping import tap, tap_chunks_of, tap_speed_of


class RunInterrupted(RuntimeError):
    """Ctrl-C during a run: the state after the last completed chunk is in ``checkpoint`` (step ``step``)."""

    def __init__(self, checkpoint, step, time_s):
        self.checkpoint, self.step, self.time_s = checkpoint, step, time_s
        super().__init__(f"interrupted: the state after step {step} (t = {time_s:.6g} s) is in {checkpoint}")


class _Batch:
    """B members of one engine: their params (stacked when B > 1) and the regrowths so far. When the
    member axis is spread over d devices and d does not divide B, the batch is padded with copies of
    its last member (computed and dropped)."""

    def __init__(self, engine, params, chunk, members, slabs=None):
        self.engine, self.chunk, self.regrowths, self.members, self.slabs = engine, chunk, 0, members, slabs
        self.migrated = 0
        self.pad = engine.batch_size - members
        params = list(params) + [params[-1]] * self.pad
        self.params = params[0] if engine.batch_size == 1 else stack(params, engine.member_sharding)

    def initial_forces(self, states):
        """The members' forces at t = 0 from the chunk's program (``engine.forces_by_chunk``)."""
        padded = list(states) + [states[-1]] * self.pad
        return forces_by_chunk(self.engine, padded, self.params, self.chunk)[:self.members]

    def advance(self, states, end_step):
        """The member states one chunk later, or at ``end_step`` if that comes first (``engine.advance``:
        overflow regrown, chunk redone). Every chunk ends on a multiple of the chunk length or at the run's
        last step, also the first one of a run resumed from a state between them, so a resumed run takes
        its steps in the chunks of the run made in one go (bit for bit)."""
        padded = list(states) + [states[-1]] * self.pad
        end = np.full(np.shape(self.params.end_step), float(end_step))
        params = dataclasses.replace(self.params, end_step=jnp.asarray(end) if self.engine.member_sharding is None
                                     else jax.device_put(end, self.engine.member_sharding))
        try:
            if self.slabs is None:
                out, grown = advance(self.engine, padded, params, self.chunk)
            else:
                out, grown = self.slabs.advance(padded, params, self.chunk)
                self.migrated += self.slabs.last_chunk["migrated"]
        except SimulationFailure as fail:
            fail.member = min(fail.member, self.members - 1)  # a pad copy fails as its original does
            raise
        self.regrowths += grown
        return out[:self.members]


FORCES_BY_CHUNK_AT_MOST = 1_000_000  # particle-steps of a chunk whose program may give the forces at t = 0
QUATERNION_TOLERANCE = 1e-6  # | |q| - 1 | of a loaded orientation (the integrator keeps ~1e-15)


def check_loaded_state(state, case, path):
    """RunFileError naming the dataset of ``path`` unless ``state`` is a state this case can continue:
    finite positions, velocities, orientations and spins, unit quaternions, every active particle
    inside the domain (x, y in the periodic box, z between the plates), array shapes consistent with
    the case's particle count and the neighbour list's capacities."""
    p, nb = state.particles, state.neighbors
    n = case["particles"]["count"]
    d = case["domain"]
    domain = domain_of(case)
    family = geometry_of(case)

    def bad(dataset, why):
        return RunFileError(f"{path}: state/{dataset} {why}: the checkpoint is damaged or not this run's; "
                            "continue from an earlier copy, or start again with --force")

    shapes = {"particles/position": (p.position, (n, 3)), "particles/velocity": (p.velocity, (n, 3)),
              "particles/orientation": (p.orientation, (n, 4)), "particles/angular_velocity": (p.angular_velocity,
                                                                                               (n, 3)),
              "particles/active": (p.active, (n,)), "neighbors/i": (nb.i, (nb.capacity,)),
              "neighbors/j": (nb.j, (nb.capacity,)), "tangential": (state.tangential, (nb.capacity, 3 * family.contacts_per_pair)),
              "wall_tangential": (state.wall_tangential, (n, len(domain.wall_list), 3 * family.contacts_per_body))}
    for name, (a, want) in shapes.items():
        if tuple(np.shape(a)) != want:
            raise bad(name, f"has shape {tuple(np.shape(a))}, the case and the neighbour capacities need {want}")
    if np.shape(state.pair_state)[0] != nb.capacity:
        raise bad("pair_state", f"has {np.shape(state.pair_state)[0]} rows for a neighbour capacity of {nb.capacity}")
    for name, a in (("i", nb.i), ("j", nb.j)):
        a = np.asarray(a)
        if a.size and (a.min() < 0 or a.max() > n):
            raise bad(f"neighbors/{name}", f"holds particle index {int(a.min() if a.min() < 0 else a.max())} "
                      f"outside 0 .. {n}")
    act = np.asarray(p.active, bool)
    for name in ("position", "velocity", "orientation", "angular_velocity"):
        a = np.asarray(getattr(p, name))[act]
        wrong = ~np.all(np.isfinite(a), axis=1)
        if np.any(wrong):
            k = int(np.nonzero(act)[0][np.argmax(wrong)])
            raise bad(f"particles/{name}", f"holds a non-finite value (particle {k}: {np.asarray(getattr(p, name))[k]})")
    norm = np.linalg.norm(np.asarray(p.orientation)[act], axis=1)
    off = np.abs(norm - 1.0) > QUATERNION_TOLERANCE
    if np.any(off):
        k = int(np.nonzero(act)[0][np.argmax(off)])
        raise bad("particles/orientation", f"holds a quaternion of norm {norm[np.argmax(off)]:.9g} (particle {k}), "
                  "not a unit quaternion")
    x = np.asarray(p.position)[act]
    slack = 1e-9 * max(d["lx"], d["ly"], d["lz"])
    t = int(state.step) * case.resolved.dt  # between the walls where they are now
    heights = {w.name: float(w.position_at(t)[0][2]) for w in domain.wall_list}
    lo, hi = min(0.0, heights.get("floor", 0.0)), max(d["lz"], heights.get("lid", d["lz"]))
    outside = ((x[:, 0] < -slack) | (x[:, 0] > d["lx"] + slack) | (x[:, 1] < -slack) | (x[:, 1] > d["ly"] + slack)
               | (x[:, 2] < lo - slack) | (x[:, 2] > hi + slack))
    if np.any(outside):
        k = int(np.nonzero(act)[0][np.argmax(outside)])
        raise bad("particles/position", f"puts particle {k} at {x[np.argmax(outside)]} m, outside the domain "
                  f"[0, {d['lx']:g}] x [0, {d['ly']:g}] x [{lo:g}, {hi:g}] m")


def finished_run(case, out_dir):
    """The summary of the run in ``out_dir`` if its checkpoint is already at the case's last step (a
    resume has nothing to run and changes nothing), else None; the case is checked against the
    stored one as any resume's is."""
    path = os.path.join(out_dir, "checkpoint.h5")
    step, attrs = checkpoint_info(path)
    check_resume(stored_case(str(attrs["case"]), source=path), case, path)
    summary_path = os.path.join(out_dir, "summary.json")
    if step < case.resolved.steps or not os.path.isfile(summary_path):
        return None
    try:
        return read_json(summary_path)
    except (OSError, ValueError):
        return None  # a damaged summary is made again by running (nothing is left to run)


def _resumed_states(cases, out_dirs):
    """Every member's checkpoint, checked against its case and for a sound state; all at one step."""
    states = []
    for case, d in zip(cases, out_dirs):
        path = os.path.join(d, "checkpoint.h5")
        state, attrs = read_checkpoint(path)
        check_resume(stored_case(str(attrs["case"]), source=path), case, path)
        if not isinstance(state, SimState):
            raise RunFileError(f"{path} holds no run state")
        check_loaded_state(state, case, path)
        empty = geometry_of(case).empty_stats()
        if type(state.pair_stats) is not type(empty):  # a checkpoint of the former state layout
            state = dataclasses.replace(state, pair_stats=empty)
        states.append(state)
    steps = {int(s.step) for s in states}
    if len(steps) > 1:
        raise RunFileError(f"the batch's checkpoints are at different steps {sorted(steps)} ({', '.join(out_dirs)}): "
                           "they were not written by one run; rerun the batch with --force")
    return states


def snapshot_chunks(n_chunks, snapshots):
    """The chunks after which the ``[run] snapshots`` snapshots are taken: evenly spaced, the last at the end of
    the run (ceil(i n / N) for i = 1 .. N of n chunks); a tapped run adds one before each tap."""
    return {-(-i * n_chunks // snapshots) for i in range(1, snapshots + 1)} if snapshots else set()


def run_batch(cases, out_dirs, resume=False, progress=None, devices=None, writes=True):
    """Run cases that share one compiled step (equal ``ensemble.batch_key``) together, each into
    its directory (prepared by the caller: ``run_dir``); return their summaries.

    resume=True continues every member from its ``checkpoint.h5`` bit for bit (the case may
    differ from the stored one only by a longer ``[run] duration``). devices: how many local
    devices the members are spread over (None: all; see ``engine.member_devices``); each member
    gives the same result as on one device. One case (B = 1) with devices > 1: the column cut into
    that many z-slabs, one per local device (``device.decomposition``), the same physics as on one;
    under ``jax.distributed`` the first ``devices`` devices of all processes, every process running this
    loop and only the one with ``writes`` (process 0) writing files."""
    if len({batch_key(c) for c in cases}) != 1:
        raise ValueError("run_batch: the cases differ in shapes or compiled settings (see ensemble.batch_key); "
                         "run them separately")
    b = len(cases)
    compiles = compile_log()
    mark = compiles.mark()
    states = _resumed_states(cases, out_dirs) if resume else None
    devs = member_devices(len(cases), devices) if len(cases) > 1 else None
    padded = len(cases) if not devs or len(devs) == 1 else -(-len(cases) // len(devs)) * len(devs)
    engine = build(cases[0], batch_size=padded, devices=devs)
    slabs = None
    if len(cases) == 1 and devices is not None and devices > 1:
        devs = member_devices(devices, devices) if jax.process_count() == 1 else jax.devices()[:devices]
        slabs = slab_decomposition(engine, devs)
    params = [params_of(c) for c in cases]
    dt = float(params[0].dt)
    n_chunks, chunk = steps_of(cases[0])
    run = cases[0]["run"]
    batch = _Batch(engine, params, chunk, len(cases), slabs)
    if states is None:
        # no slabs, a chunk of the batch cheaper than compiling a force pass (2-5 s here): the forces at t = 0
        # from the chunk's own program (one compile fewer; a bigger chunk's run would cost more than that
        # compile). Superquadrics so only alone (a batch's first pass sizes its members' common buffer), their
        # buffer then sized for every listed pair within reach (Engine.initial_state)
        buffered = engine.geometry.buffered
        by_chunk = (slabs is None and (not buffered or engine.batch_size == 1)
                    and engine.batch_size * cases[0]["particles"]["count"] * chunk <= FORCES_BY_CHUNK_AT_MOST)
        states = [initial_state_of(c, engine, p, forces=not by_chunk or buffered,
                                   chunk_steps=chunk if by_chunk and buffered else None)
                  for c, p in zip(cases, params)]
        if by_chunk and not buffered:
            states = batch.initial_forces(states)
    tomls = [to_toml(c) for c in cases]
    start = int(states[0].step)
    walls = engine.domain.wall_list
    box = (engine.domain.lx, engine.domain.ly, engine.domain.z_top - engine.domain.z_bottom)
    writers = [RunWriter(d, t, dt, append=resume, resume_step=start if resume else None, walls=walls, box=box,
                         precision=run["precision"])
               if writes else UnwrittenRun(walls) for d, t in zip(out_dirs, tomls)]
    snap_chunks = snapshot_chunks(n_chunks, run["snapshots"])
    if not resume:
        for w, s in zip(writers, states):
            w.record(s, dt)
    streams = [stream_of(c) for c in cases]
    batch_chunks = stream_interval_of(cases[0])[1] if streams[0] is not None else 0
    tap_chunks, tap_speed = tap_chunks_of(cases[0]), tap_speed_of(cases[0])
    snapped = [-1 for _ in states]

    def snapshot(members):  # at most one snapshot a step (a tap's measurement may fall on a regular one)
        for m, (w, s) in enumerate(zip(writers, members)):
            if snapped[m] != int(s.step):
                w.snapshot(s, dt)
                snapped[m] = int(s.step)
    checkpoints = [os.path.join(d, "checkpoint.h5") for d in out_dirs]
    saved = [start if resume else -1] * b

    def save(members):  # the checkpoint and run.h5's stored case change together, once the case has run
        for m, s in enumerate(members if writes else []):
            if saved[m] != int(s.step):
                write_checkpoint(checkpoints[m], s, tomls[m])
                writers[m].store_case()
                saved[m] = int(s.step)

    def failure_file(m, state, info):
        if not writes:
            return os.path.join(out_dirs[m], "checkpoint_failure.h5 (written by process 0)")
        return write_checkpoint(os.path.join(out_dirs[m], "checkpoint_failure.h5"), state, tomls[m], info)

    who = (lambda m: "") if b == 1 else (lambda m: f"batch member {m} ({out_dirs[m]}): ")
    total = cases[0].resolved.steps
    done = start // chunk if start < total else n_chunks  # a resume from a state between chunks finishes its chunk
    show = run["progress"] if progress is None else progress
    bar = None
    if show:
        bar = tqdm(total=total, initial=min(start, total), unit="step", dynamic_ncols=True, mininterval=1.0)
    t0 = time.perf_counter()
    steps_run = 0
    completed = states
    try:
        with interrupts.deferred():
            interrupts.stop_if_requested()  # pressed while the run was set up: its first state is the checkpoint
            for k in range(done, n_chunks):
                completed = states  # a chunk boundary: what a Ctrl-C saves (before this chunk's insertion)
                if batch_chunks and k % batch_chunks == 0:
                    inserted = []
                    for m, (s, st, c, p) in enumerate(zip(states, streams, cases, params)):
                        try:
                            inserted.append(insert_batch(s, st, k * chunk * dt, c))
                        except InsertionError as exc:
                            path = failure_file(m, s, {"reason": str(exc), "failed_step": int(s.step)})
                            raise InsertionError(f"{who(m)}{exc}; state before the batch written to {path}") from None
                    states = inserted
                if k in tap_chunks:  # the bed measured; then the tap (none after the last tap's rest)
                    snapshot(states)
                    if tap_chunks[k] < cases[0]["tapping"]["taps"]:
                        states = [tap(s, tap_speed) for s in states]
                try:
                    states = completed = batch.advance(states, min((k + 1) * chunk, total))
                except SimulationFailure as fail:
                    m = fail.member
                    path = failure_file(m, fail.state, {"failed_step": fail.step, "failed_particle": fail.particle,
                                                        "reason": fail.reason})
                    raise SimulationFailure(f"{who(m)}{fail.reason}", fail.step, fail.particle, fail.state,
                                            path) from None
                steps_run = int(states[0].step) - start
                rows = [w.record(s, dt) for w, s in zip(writers, states)]
                if k + 1 in snap_chunks or (k + 1 == n_chunks and tap_chunks):
                    snapshot(states)
                if (k + 1) % run["checkpoint_every"] == 0 or k + 1 == n_chunks:
                    save(states)
                if bar is not None:
                    wall = time.perf_counter() - t0
                    active = sum(r["n_active"] for r in rows)
                    bar.update(int(states[0].step) - bar.n)
                    bar.set_postfix(t=f"{rows[0]['time']:.3e}s", N=active, contacts=rows[0]["contacts"],
                                    rate=f"{active * steps_run / max(wall, 1e-9):.3g}p-st/s")
                if interrupts.requested() and k + 1 < n_chunks:
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
            bar = None
        save(completed)
        step = int(completed[0].step)
        where = checkpoints[0] if b == 1 else f"checkpoint.h5 of {', '.join(out_dirs)}"
        raise RunInterrupted(where, step, step * dt) from None
    finally:
        if bar is not None:
            bar.close()
    for m, s in enumerate(states if writes else []):
        if saved[m] != int(s.step) or steps_run == 0:  # nothing left to run: the checkpoint takes the case
            write_checkpoint(checkpoints[m], s, tomls[m])
            writers[m].store_case()
    jax.block_until_ready(states)
    wall = time.perf_counter() - t0
    compiled = compiles.since(mark)  # this invocation's compilations (a batch's members share them)
    summaries = []
    for c, s, d in zip(cases, states, out_dirs):
        summary = {**summarize(c, s, dt, wall, steps_run, batch.regrowths), **compiled}
        if slabs is not None:
            summary.update(devices=slabs.n_devices, decomposition="z-slabs", migrations=batch.migrated)
        if b > 1:
            summary["ensemble_size"] = b
            summary["ensemble_particle_steps_per_s"] = b * summary["particle_steps_per_s"]
            summary["devices"] = len(devs)
        summaries.append(summary)
    return summaries


def summarize(case, state, dt, wall, steps_run, regrowths=0) -> dict:
    """Summary of a finished run: counts, energies, neighbour work and speed (the bed is added by the
    post-run report: ``report.report_run``)."""
    p = state.particles
    n = int(np.sum(np.asarray(p.active)))
    return {
        "name": case["run"]["name"], "jaxdem_version": jaxdem.__version__,
        "steps": int(state.step), "time_s": int(state.step) * dt, "dt_s": dt, "particles": n,
        "kinetic_energy_J": kinetic_energy(p), "contacts": int(state.contacts),
        "contacts_per_particle": 2 * int(state.contacts) / max(n, 1),
        "max_overlap_ratio": float(state.max_overlap_ratio),
        "neighbour_builds": int(state.neighbors.n_builds),
        "neighbour_reallocations": regrowths, "wall_time_s": wall,
        "shape": case["particles"]["shape"], "insertion": case["insertion"]["kind"],
        "box_m": [case["domain"]["lx"], case["domain"]["ly"], case["domain"]["lz"]],
        "particle_steps_per_s": n * steps_run / max(wall, 1e-9),
    }
