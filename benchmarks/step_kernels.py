"""Kernels a step executes: counted in a profile of a running chunk, and in its optimized HLO (not a timed test).

    python benchmarks/step_kernels.py [--tree PATH] [--cubes 300] [--spheres 1000] [--steps 50]
        [--stragglers solve|next_step] [--by-function] [--unrolled auto|on|off] [--precision double|mixed]

**Executed** (the measure that matters on a GPU, where every kernel is a launch): the work of
benchmarks/ab_engines.py is advanced twice (capacities grown, warm starts in place), then one chunk of
``--steps`` steps runs under ``jax.profiler``; XLA's CPU runtime records every kernel (thunk) it
executes, so the profile holds each fusion and each other kernel as many times as it ran, loops' real
trip counts and the steps that rebuilt the neighbour list included. Printed per step: fusions, other
kernels (sort, scatter, gather, copy, ...) and their sum; control flow (while, conditional) is not a
kernel and is left out. ``--stragglers``: the cube geometry's option (trees that have it). ``--unrolled on``:
the midway solve's first stage in the written-out form taken off the CPU (``UNROLLED_FIRST_STAGE``), to count
that program's kernels here.
``--by-function``: also the executed kernels of the cube step by the function of the step they come from
(each of a list of the step's functions traced under a ``jax.named_scope``; nested names joined by /,
"(unscoped)": copies, the loop counters and what lies outside those functions).

**In the HLO** (a static estimate, kept for comparison with earlier figures):

The chunk (``engine.run_chunk``: ``lax.scan`` of the step) of benchmarks/ab_engines.py's work, from source
tree ``--tree`` (default: this one), is compiled for the CPU and its HLO text read: the scan's while
body holds the step, ``cond(status == ok, advance, keep)``. Counted along the path of an ordinary step
(the advance branch; in it every nested ``cond`` takes its false branch: no neighbour rebuild, no
history remap, no support fallback; an inner loop whose trip count XLA knows, e.g. a fixed number of
Newton iterations, that many times, one whose count depends on the data, e.g. the passes over flagged
pairs, once):
fusions (each one kernel launch on a GPU) and the other ops that are not free (sort, scatter, custom
calls, ...; tuples, parameters, constants, bitcasts and get-tuple-element are left out). Also printed:
the same counts over the whole program, every branch taken or not.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys

sys.path.insert(0, os.path.dirname(__file__))

FREE = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "opt-barrier",
        "partition-id", "replica-id"}


def _split_type(rest):
    """(type, remainder) of an instruction's right-hand side."""
    rest = rest.strip()
    if rest.startswith("("):
        depth = 0
        for k, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                return rest[:k + 1], rest[k + 1:].strip()
    head, _, tail = rest.partition(" ")
    return head, tail.strip()


def parse(text):
    """{computation: [(opcode, attributes text)]} and the entry computation's name."""
    comps, entry, current = {}, None, None
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("//"):
            continue
        if not line.startswith(" ") and line.rstrip().endswith("{"):
            name = line.split()[1] if line.startswith("ENTRY") else line.split()[0]
            current = name.lstrip("%")
            comps[current] = []
            if line.startswith("ENTRY"):
                entry = current
            continue
        if line.startswith("}"):
            current = None
            continue
        if current is None or "=" not in line:
            continue
        rhs = line.split("=", 1)[1]
        _, rest = _split_type(rhs)
        m = re.match(r"([\w-]+)\(", rest)
        if m:
            comps[current].append((m.group(1), rest))
    return comps, entry


def _ref(attrs, key):
    m = re.search(key + r"=%?([\w.-]+)", attrs)
    return m.group(1) if m else None


def size(comps, name, seen=None):
    """Instructions of computation ``name`` with those of every computation it calls."""
    seen = {} if seen is None else seen
    if name not in seen:
        seen[name] = 0
        seen[name] = len(comps.get(name, [])) + sum(
            size(comps, ref, seen) for _, attrs in comps.get(name, [])
            for ref in re.findall(r"(?:condition|body|to_apply|calls|true_computation|false_computation)=%?([\w.-]+)",
                                  attrs) + [b.strip().lstrip("%") for m in re.findall(r"branch_computations=\{([^}]*)\}",
                                                                                      attrs) for b in m.split(",")])
    return seen[name]


def count(comps, name, path, depth=0, scan=True, step_size=None):
    """(fusions, other kernels) executed by computation ``name``; path: True = the ordinary step's path
    (a conditional around the whole step, ``cond(status == ok, advance, keep)`` in earlier trees:
    its true branch; every other conditional: its false branch; a loop with a trip count known to XLA that
    many times, another once), False = every branch once. scan: the first loop met is the chunk's scan
    over steps, counted once (per step). The step's conditional is told from the others by its size: its
    true branch holds most of the step's instructions."""
    fusions = other = 0
    for op, attrs in comps.get(name, []):
        if op == "fusion":
            fusions += 1
        elif op == "while":
            trips = re.search(r'known_trip_count":\{"n":"(\d+)"', attrs)
            times = 1 if scan or not path or trips is None else int(trips.group(1))
            for key in ("condition", "body"):
                ref = _ref(attrs, key)
                f, o = count(comps, ref, path, depth, scan=False,
                             step_size=size(comps, ref) if scan and key == "body" else step_size)
                fusions, other = fusions + times * f, other + times * o
        elif op == "conditional":
            branches = re.findall(r"(?:true_computation|false_computation)=%?([\w.-]+)", attrs)
            if not branches:
                m = re.search(r"branch_computations=\{([^}]*)\}", attrs)
                branches = [b.strip().lstrip("%") for b in m.group(1).split(",")] if m else []
            if path and len(branches) == 2:
                true_first = "true_computation" in attrs.split("false_computation")[0]
                t, f_ = (branches if true_first else branches[::-1])
                whole_step = depth == 0 and step_size is not None and size(comps, t) > 0.5 * step_size
                pick = [t] if whole_step else [f_]
            elif path:
                pick = branches[-1:]
            else:
                pick = branches
            for b in pick:
                f, o = count(comps, b, path, depth + 1, scan, step_size)
                fusions, other = fusions + f, other + o
            other += 1  # the branch decision itself
        elif op == "call":
            f, o = count(comps, _ref(attrs, "to_apply"), path, depth, scan, step_size)
            fusions, other = fusions + f, other + o
        elif op not in FREE:
            other += 1
    return fusions, other


CONTROL = ("while", "conditional", "call")


SCOPED = {  # module -> functions traced under a named scope for --by-function (those a tree has)
    "jaxdem.device.shapes.superquadric": (
        "superquadric_pairs", "superquadric_pair", "_newton", "_residual", "_surface_parameter",
        "_fallback_where_needed", "_on_flagged", "obb_gap", "midway_gap_bound", "quaternion_to_matrix"),
    "jaxdem.device.step": ("kick_drift", "kick_after", "non_finite", "compute_forces"),
    "jaxdem.device.neighbors": ("remap_pair_history",),
    "jaxdem.device.forces": ("pair_force",),
    "jaxdem.device.compaction": ("prefix_count",),
}


def scope_functions(sim):
    """Trace the step's functions (``SCOPED`` and the neighbour update) under named scopes S_<name>."""
    import functools
    import importlib
    import jax

    def scoped(f, name):
        if getattr(f, "_scoped", False):  # already (an earlier engine's call)
            return f

        @functools.wraps(f)
        def g(*a, **k):
            with jax.named_scope("S_" + name):
                return f(*a, **k)
        g._scoped = True
        return g
    for module, names in SCOPED.items():
        try:
            m = importlib.import_module(module)
        except ModuleNotFoundError:
            continue
        for name in names:
            if hasattr(m, name):
                setattr(m, name, scoped(getattr(m, name), name))
    object.__setattr__(sim.neighbor_fns, "update", scoped(sim.neighbor_fns.update, "neighbor_update"))


def by_function(kernels, hlo_text, n_steps):
    """{function path: per step} of the profile's per-kernel values (counts, or durations) by the HLO's op names."""
    import collections
    op_of = {}
    for line in hlo_text.splitlines():
        m = re.match(r"\s*(?:ROOT )?%?([\w.-]+) = ", line)
        op = re.search(r'op_name="([^"]+)"', line)
        if m and op:
            op_of[m.group(1)] = op.group(1)
    out = collections.Counter()
    for k, v in kernels.items():
        scopes = re.findall(r"S_(\w+)", op_of.get(k, ""))
        out["/".join(scopes) or "(unscoped)"] += v / n_steps
    return dict(out.most_common())


def _profiled_chunk(sim, params, s0, n_steps):
    """(kernel events, chunk, its input state) of one profiled chunk of ``n_steps`` steps (the work advanced
    twice first, and again while a chunk from it would overflow: capacities grown, warm starts in place;
    compiled outside the profile). Kernel events: the
    trace's complete events of the kernels (thunks) XLA's CPU runtime ran, control flow left out."""
    import glob
    import gzip
    import shutil
    import tempfile
    import jax
    s1 = jax.block_until_ready(sim.advance(s0, params, n_steps))  # grow what overflows, warm starts
    s1 = jax.block_until_ready(sim.advance(s1, params, n_steps))
    chunk = sim.run_chunk  # the engine's own program (its compile options: jaxdem/device/compiler.py)
    for _ in range(5):  # compile outside the profile; a chunk that would overflow a capacity: grow it first
        if int(jax.block_until_ready(chunk(s1, params, n_steps)).status) == 0:
            break
        s1 = jax.block_until_ready(sim.advance(s1, params, n_steps))
    where = tempfile.mkdtemp(prefix="step_kernels_")
    try:
        with jax.profiler.trace(where, create_perfetto_trace=True):
            out = jax.block_until_ready(chunk(s1, params, n_steps))
        trace = json.load(gzip.open(glob.glob(os.path.join(where, "**", "perfetto_trace.json.gz"),
                                              recursive=True)[0]))
    finally:
        shutil.rmtree(where, ignore_errors=True)
    if int(out.status) != 0:
        raise SystemExit(f"the profiled chunk stopped (status {int(out.status)}): counts would be of a frozen state")
    events = [e for e in trace["traceEvents"] if e.get("ph") == "X" and re.fullmatch(r"[a-z][\w.-]*", e["name"] or "")
              and not e["name"].startswith(CONTROL)]
    return events, chunk, s1


def executed(sim, params, s0, n_steps, functions=False):
    """(fusions, other kernels) per step executed by ``n_steps`` steps of the chunk, from a CPU profile
    (and with ``functions``, the kernels per step by function, ``by_function``)."""
    import collections
    events, chunk, s1 = _profiled_chunk(sim, params, s0, n_steps)
    kernels = collections.Counter(e["name"] for e in events)
    fusions = sum(v for k, v in kernels.items() if "fusion" in k or k.startswith("wrapped_"))
    other = sum(kernels.values()) - fusions
    if functions:
        text = chunk.lower(s1, params, n_steps).compile().as_text()
        return fusions / n_steps, other / n_steps, by_function(kernels, text, n_steps)
    return fusions / n_steps, other / n_steps


def kernel_time_by_function(sim, params, s0, n_steps):
    """{function path: kernel time per step [us]} of a profiled chunk (functions as in ``by_function``; call
    ``scope_functions(sim)`` before the engine first compiles). Kernel time: the sum of the kernels'
    durations, which leaves out the runtime's overhead between them (the profile's own is large)."""
    events, chunk, s1 = _profiled_chunk(sim, params, s0, n_steps)
    durations = {}
    for e in events:
        durations[e["name"]] = durations.get(e["name"], 0.0) + e.get("dur", 0.0)
    return by_function(durations, chunk.lower(s1, params, n_steps).compile().as_text(), n_steps)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", default=os.path.join(os.path.dirname(__file__), ".."))
    ap.add_argument("--cubes", type=int, default=300)
    ap.add_argument("--spheres", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=50, help="steps of the profiled chunk")
    ap.add_argument("--stragglers", default=None, help="the cube geometry's option (default: its default)")
    ap.add_argument("--by-function", action="store_true", help="the cube step's kernels by function")
    ap.add_argument("--unrolled", choices=("auto", "on", "off"), default="auto",
                    help="the midway solve's first stage written out (on: the form taken off the CPU) or a loop "
                         "(off: the CPU's); auto: as this backend takes it (trees that have the option)")
    ap.add_argument("--precision", choices=("double", "mixed"), default="double",
                    help="[run] precision of the engines (mixed: the laws and the midway solve in float32)")
    args = ap.parse_args(argv)
    import ab_engines
    mods = ab_engines._load(args.tree)
    superquadric = mods["shapes.superquadric"]
    if args.unrolled != "auto" and hasattr(superquadric, "UNROLLED_FIRST_STAGE"):
        superquadric.UNROLLED_FIRST_STAGE = args.unrolled == "on"
    out = {"tree": os.path.abspath(args.tree)}
    out["stragglers"] = args.stragglers or "default"
    out["unrolled"] = args.unrolled
    out["precision"] = args.precision
    for kind, n in (("spheres", args.spheres), ("cubes", args.cubes)):
        if n <= 0:  # --spheres 0 / --cubes 0: that kind left out
            continue
        sim, params, s0 = ab_engines._setup(mods, n, kind == "cubes", stragglers=args.stragglers if kind == "cubes"
                                            else None, precision=args.precision)
        text = sim.run_chunk.lower(s0, params, 10).compile().as_text()
        comps, entry = parse(text)
        step_f, step_o = count(comps, entry, True)
        all_f, all_o = count(comps, entry, False)
        functions = args.by_function and kind == "cubes"
        if functions:
            scope_functions(sim)
        ex = executed(sim, params, s0, args.steps, functions)
        ex_f, ex_o = ex[:2]
        out[kind] = dict(particles=n, executed_fusions=round(ex_f, 1), executed_other_kernels=round(ex_o, 1),
                         executed_kernels=round(ex_f + ex_o, 1), step_fusions=step_f, step_other_kernels=step_o, program_fusions=all_f,
                         program_other_kernels=all_o,
                         program_fusion_instructions=sum(op == "fusion" for c in comps.values() for op, _ in c))
        if functions:
            out[kind]["executed_by_function"] = {k: round(v, 1) for k, v in ex[2].items()}
        print(kind, json.dumps(out[kind]), flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
