"""XLA's CPU fusion emitters: the LLVM-IR emitters jaxdem compiles with (``jaxdem.device.compiler``) against
XLA's defaults (its MLIR emitters), for every variant (``JAXDEM_XLA_EMITTERS=llvm`` in this process: the
measurement behind each family's ``xla_default_emitters``).

The work is bench_cubes.py's (spheres of the cubes' volume-equivalent radius, the paper's cubes on the
n = 8 path and on the any-n path, JKR + vdW, volume fraction 0.15, fully periodic, rebuilds included).
Each variant is built twice in this one process: once with XLA's default options
(``compiler.xla_defaults()``), once with the LLVM-IR emitters; the XLA compile seconds of each build (its engine, its
first passes and two warm-up chunks: the backend compile time JAX reports) are summed, then all the
engines are timed in turns (one chunk each per round), so load changes hit both alike. The speed ratio is
the median over the rounds of each round's defaults/LLVM-IR time ratio (> 1: the LLVM-IR emitters run faster).
No persistent compile cache is used (every compile is a real one).

    python benchmarks/bench_compile.py [--sizes 4000] [--steps 40] [--repeats 7]
"""
from __future__ import annotations

import contextlib
import os
import sys

import jax.monitoring as monitoring
import numpy as np

os.environ["JAXDEM_XLA_EMITTERS"] = "llvm"  # the LLVM-IR emitters for every variant (the any-n step too)
sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from bench_cubes import arguments, prepare, timed_in_turns  # noqa: E402
from jaxdem.device.compiler import compiler_options, xla_defaults  # noqa: E402

_compile = [0.0]


def _on_duration(event, duration, **_):
    if event == "/jax/core/compile/backend_compile_duration":
        _compile[0] += duration


monitoring.register_event_duration_secs_listener(_on_duration)

VARIANTS = {"spheres": dict(cubes=False), "cubes, n = 8 path": dict(cubes=True, shape_exponent=8),
            "cubes, any-n path": dict(cubes=True)}


def built(n, steps, options, kw):
    """(chunk, XLA compile seconds of its build): a bench_cubes variant built with the LLVM-IR emitters or XLA's defaults."""
    _compile[0] = 0.0
    with (contextlib.nullcontext() if options else xla_defaults()):
        chunk = prepare(n, steps=steps, **kw)
    return chunk, _compile[0]


def main():
    args = arguments([4000], 40, 7)
    print(f"the LLVM-IR emitters' options: {compiler_options() or 'none (not accepted here: both are XLA defaults)'}")
    print("| N | variant | compile, XLA defaults [s] | compile, LLVM-IR emitters [s] | p-steps/s, XLA defaults | "
          "p-steps/s, LLVM-IR | LLVM-IR speed / defaults |")
    print("|---|---|---|---|---|---|---|")
    for n in args.sizes:
        chunks, seconds = {}, {}
        for name, kw in VARIANTS.items():
            for options in (False, True):
                chunks[(name, options)], seconds[(name, options)] = built(n, args.steps, options, kw)
        res = timed_in_turns(chunks, args.repeats)
        for name in VARIANTS:
            t0, t1 = (np.asarray(res[(name, o)][0]) for o in (False, True))
            print(f"| {n} | {name} | {seconds[(name, False)]:.1f} | {seconds[(name, True)]:.1f} "
                  f"| {n * args.steps / np.nanmedian(t0):.3g} | {n * args.steps / np.nanmedian(t1):.3g} "
                  f"| {float(np.nanmedian(t0 / t1)):.2f} |", flush=True)


if __name__ == "__main__":
    main()
