"""Test set-up: the helpers on the path, and one persistent XLA compilation cache for the whole suite.

Many tests compile the same programs (a two-sphere engine, a one-cube engine, the tiny cases the CLI,
notebook and sweep tests run); with the cache each is compiled once per machine and shared by the
pytest-xdist workers and the subprocesses they start (``JAX_COMPILATION_CACHE_DIR`` is inherited).
The cache is keyed by the program, the JAX version and the flags, so a stale entry is never used;
``make clean`` removes it.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache"))

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the small programs too, as the CLI stores them
