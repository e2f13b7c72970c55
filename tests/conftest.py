"""Test set-up: the helpers on the path, one persistent XLA compilation cache for the whole suite, and
the fastest-compiling XLA fusion emitters.

Many tests compile the same programs (a two-sphere engine, a one-cube engine, the tiny cases the CLI,
notebook and sweep tests run); with the cache each is compiled once per machine and shared by the
pytest-xdist workers and the subprocesses they start (``JAX_COMPILATION_CACHE_DIR`` is inherited).
The cache is keyed by the program, the JAX version and the flags, so a stale entry is never used;
``make clean`` removes it.

The suite is compile-bound, so every program is compiled with XLA's LLVM-IR fusion emitters
(``JAXDEM_XLA_EMITTERS=llvm``, inherited by the subprocesses too; ``jaxdem/device/compiler.py``), the
any-n superquadric step included, which runs faster with XLA's default emitters in long runs and takes
them there (``auto``); tests' own ``jit``s of library functions use ``jaxdem.device.compiler.jit``.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache"))
os.environ.setdefault("JAXDEM_XLA_EMITTERS", "llvm")

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the small programs too, as the CLI stores them
