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
writes run.h5, checkpoints and summary.json; analysis and figures are the
caller's.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

import jax

from jaxdem.host.compilation import compile_log
from jaxdem.host.config import check_resume, stored_case, stream_interval_of, to_toml
from jaxdem.host.insertion import InsertionError
from jaxdem.host.io import RunFileError, RunWriter, UnwrittenRun, read_checkpoint, write_checkpoint, write_summary
from jaxdem.device.engine import SimulationFailure, advance, build, member_devices, stack
from jaxdem.device.step import SimState


class RunInterrupted(RuntimeError):
    """Ctrl-C during a run: the state after the last completed chunk is in ``checkpoint`` (step ``step``)."""

    def __init__(self, checkpoint, step, time_s):
        self.checkpoint, self.step, self.time_s = checkpoint, step, time_s
        super().__init__(f"interrupted: the state after step {step} (t = {time_s:.6g} s) is in {checkpoint}")


class _StopOnInterrupt:
    """While the loop runs, the first SIGINT asks it to stop after the current chunk (a clean
    checkpoint); a second one raises KeyboardInterrupt at once. Only in the main thread."""

    def __init__(self):
        self.requested = False
        self._old = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\ninterrupt: stopping after the current chunk (Ctrl-C again to stop at once)", file=sys.stderr,
              flush=True)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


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

    def advance(self, states):
        """The member states one chunk later (``engine.advance``: overflow regrown, chunk redone)."""
        padded = list(states) + [states[-1]] * self.pad
        try:
            if self.slabs is None:
                out, grown = advance(self.engine, padded, self.params, self.chunk)
            else:
                out, grown = self.slabs.advance(padded, self.params, self.chunk)
                self.migrated += self.slabs.last_chunk["migrated"]
        except SimulationFailure as fail:
            fail.member = min(fail.member, self.members - 1)  # a pad copy fails as its original does
            raise
        self.regrowths += grown
        return out[:self.members]


def _resumed_states(cases, out_dirs):
    """Every member's checkpoint, checked against its case; all at one step."""
    states = []
    for case, d in zip(cases, out_dirs):
        path = os.path.join(d, "checkpoint.h5")
        state, attrs = read_checkpoint(path)
        check_resume(stored_case(str(attrs["case"]), source=path), case, path)
        if not isinstance(state, SimState):
            raise RunFileError(f"{path} holds no run state")
        states.append(state)
    steps = {int(s.step) for s in states}
    if len(steps) > 1:
        raise RunFileError(f"the batch's checkpoints are at different steps {sorted(steps)} ({', '.join(out_dirs)}): "
                           "they were not written by one run; rerun the batch with --force")
    return states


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
    from jaxdem.host.ensemble import batch_key
    from jaxdem.host.runner import initial_state_of, insert_batch, params_of, steps_of, stream_of, summarize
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
        from jaxdem.device.decomposition import slab_decomposition
        devs = member_devices(devices, devices) if jax.process_count() == 1 else jax.devices()[:devices]
        slabs = slab_decomposition(engine, devs)
    params = [params_of(c) for c in cases]
    dt = float(params[0].dt)
    n_chunks, chunk = steps_of(cases[0])
    run = cases[0]["run"]
    if states is None:
        states = [initial_state_of(c, engine, p) for c, p in zip(cases, params)]
    batch = _Batch(engine, params, chunk, len(cases), slabs)
    tomls = [to_toml(c) for c in cases]
    start = int(states[0].step)
    writers = [RunWriter(d, t, dt, append=resume, resume_step=start if resume else None) if writes else UnwrittenRun()
               for d, t in zip(out_dirs, tomls)]
    snap_every = max(1, n_chunks // run["snapshots"]) if run["snapshots"] else None
    if not resume:
        for w, s in zip(writers, states):
            w.record(s, dt)
            if snap_every:
                w.snapshot(s, dt)
    streams = [stream_of(c) for c in cases]
    batch_chunks = stream_interval_of(cases[0])[1] if streams[0] is not None else 0
    checkpoints = [os.path.join(d, "checkpoint.h5") for d in out_dirs]
    saved = [start if resume else -1] * b

    def save(members):
        for m, s in enumerate(members if writes else []):
            if saved[m] != int(s.step):
                write_checkpoint(checkpoints[m], s, tomls[m])
                saved[m] = int(s.step)

    def failure_file(m, state, info):
        if not writes:
            return os.path.join(out_dirs[m], "checkpoint_failure.h5 (written by process 0)")
        return write_checkpoint(os.path.join(out_dirs[m], "checkpoint_failure.h5"), state, tomls[m], info)

    who = (lambda m: "") if b == 1 else (lambda m: f"batch member {m} ({out_dirs[m]}): ")
    done = start // chunk
    show = run["progress"] if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=n_chunks * chunk, initial=done * chunk, unit="step", dynamic_ncols=True, mininterval=1.0)
    t0 = time.perf_counter()
    steps_run = 0
    completed = states
    try:
        with _StopOnInterrupt() as stop:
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
                try:
                    states = completed = batch.advance(states)
                except SimulationFailure as fail:
                    m = fail.member
                    path = failure_file(m, fail.state, {"failed_step": fail.step, "failed_particle": fail.particle,
                                                        "reason": fail.reason})
                    raise SimulationFailure(f"{who(m)}{fail.reason}", fail.step, fail.particle, fail.state,
                                            path) from None
                steps_run += chunk
                rows = [w.record(s, dt) for w, s in zip(writers, states)]
                if snap_every and ((k + 1) % snap_every == 0 or k + 1 == n_chunks):
                    for w, s in zip(writers, states):
                        w.snapshot(s, dt)
                if (k + 1) % run["checkpoint_every"] == 0 or k + 1 == n_chunks:
                    save(states)
                if bar is not None:
                    wall = time.perf_counter() - t0
                    active = sum(r["n_active"] for r in rows)
                    bar.update(chunk)
                    bar.set_postfix(t=f"{rows[0]['time']:.3e}s", N=active, contacts=rows[0]["contacts"],
                                    rate=f"{active * steps_run / max(wall, 1e-9):.3g}p-st/s")
                if stop.requested and k + 1 < n_chunks:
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
        if writes:
            write_summary(d, summary)
        summaries.append(summary)
    return summaries
