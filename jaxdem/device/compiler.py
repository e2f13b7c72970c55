"""How jaxdem's programs are compiled: ``jit`` is ``jax.jit`` with the XLA options that suit a DEM step.

On the CPU, XLA's default fusion emitters (MLIR) compile a DEM chunk 1.4-1.7x more slowly than its
LLVM-IR emitters (``xla_cpu_use_fusion_emitters = False``); the step they make runs as fast for spheres,
~10 % more slowly for cubes on the integer-power path and ~25 % faster on the any-n superquadric path
(fractional powers): ``benchmarks/RESULTS.md``, "XLA's CPU fusion emitters" (``bench_compile.py``). So
jaxdem compiles with the LLVM-IR emitters except a shape family's step that runs faster with XLA's
(``xla_default_emitters``, declared by the family: the any-n superquadrics). ``JAXDEM_XLA_EMITTERS``
chooses otherwise for a process: ``auto`` (that choice, the default), ``llvm`` (the LLVM-IR emitters for
every program: the fastest compiles, what the test suite uses) or ``xla`` (XLA's defaults everywhere).

The option is given per program (``jax.jit(..., compiler_options=)``), never through the process's
``XLA_FLAGS``, and it is left out where the default backend is not the CPU (a GPU compiles as XLA
decides), where this jaxlib does not accept it (a newer XLA may drop it: one tiny program is compiled
to ask), and where the caller's ``XLA_FLAGS`` names it already (the caller's choice stands).
``xla_defaults()`` is a context in which ``jit`` gives XLA's own defaults (the benchmark's A/B).
"""
from __future__ import annotations

import contextlib
import functools
import os

import jax
import jax.numpy as jnp

try:
    from jax._src.core import trace_state_clean as _trace_state_clean  # no public equivalent in jax 0.10
except ImportError:  # a JAX without it: _top_level looks for traced arguments instead
    _trace_state_clean = None

CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
EMITTERS_ENV = "JAXDEM_XLA_EMITTERS"
EMITTERS = ("auto", "llvm", "xla")
_defaults = [False]


@functools.lru_cache(maxsize=None)
def _accepted(backend: str) -> dict:
    """The options of CPU_OPTIONS this process's default backend accepts ({} off the CPU)."""
    if backend != "cpu":
        return {}
    named = os.environ.get("XLA_FLAGS", "")
    options = {k: v for k, v in CPU_OPTIONS.items() if k not in named}
    if not options:
        return {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=options).lower(jnp.zeros((), jnp.float32)).compile()
    except Exception:  # noqa: BLE001 - an XLA that does not know the option: compile with its defaults
        return {}
    return options


def emitters() -> str:
    """The process's choice of fusion emitters: ``JAXDEM_XLA_EMITTERS`` (default ``auto``)."""
    mode = os.environ.get(EMITTERS_ENV, "auto")
    if mode not in EMITTERS:
        raise ValueError(f"{EMITTERS_ENV} = {mode!r} is not allowed; allowed: {', '.join(EMITTERS)}")
    return mode


def compiler_options(xla_default_emitters: bool = False) -> dict:
    """The XLA options a program is compiled with here ({}: XLA's defaults). xla_default_emitters: the
    program runs faster with XLA's default fusion emitters (taken unless ``JAXDEM_XLA_EMITTERS=llvm``)."""
    mode = emitters()
    if _defaults[0] or mode == "xla" or (mode == "auto" and xla_default_emitters):
        return {}
    return dict(_accepted(jax.default_backend()))


def _top_level(args, kwargs) -> bool:
    """True when called outside any trace (JAX takes compiler options only for a top-level program)."""
    if _trace_state_clean is None:  # nested when any argument is traced
        return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))
    return _trace_state_clean()


class Jitted:
    """``fun`` compiled with jaxdem's options where it is a top-level program, and as a plain ``jax.jit``
    where it is called inside another trace (an outer ``jit``, ``grad`` or ``vmap``: the outer program's
    options hold for it). ``lower``, ``trace``, ``eval_shape`` and the rest are the top-level program's."""

    def __init__(self, fun, options, kwargs):
        self._nested = jax.jit(fun, **kwargs)
        self._top = jax.jit(fun, compiler_options=options, **kwargs) if options else self._nested
        functools.update_wrapper(self, fun)

    def __call__(self, *args, **kwargs):
        f = self._top if self._top is self._nested or _top_level(args, kwargs) else self._nested
        return f(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._top, name)


def jit(fun, xla_default_emitters: bool = False, **kwargs):
    """``jax.jit(fun, **kwargs)`` with ``compiler_options(xla_default_emitters)`` (fixed when this is called)
    where it runs as a program of its own (``Jitted``)."""
    return Jitted(fun, compiler_options(xla_default_emitters), kwargs)


@contextlib.contextmanager
def xla_defaults():
    """Within: ``jit`` compiles with XLA's default options (what jaxdem's choice is compared with)."""
    _defaults[0] = True
    try:
        yield
    finally:
        _defaults[0] = False
