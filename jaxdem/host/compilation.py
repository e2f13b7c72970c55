"""XLA compilation seen from the host: where the persistent compilation cache lives, and a count of compilations.

Persistent cache. ``use_persistent_cache()`` (called first thing by the ``jaxdem`` and
``jaxdem-calibrate`` commands) points JAX's on-disk compilation cache at a per-user directory, so a
second run of the same case loads its compiled step instead of compiling it again (a cube chunk takes
20-40 s to compile on a 2-core CPU). Where it goes, in order:

- ``JAXDEM_CACHE_DIR=/some/dir``: there; ``JAXDEM_CACHE_DIR=off`` (or ``0``, ``none``, empty): no cache;
- else a cache directory JAX was already given (``JAX_COMPILATION_CACHE_DIR`` or
  ``jax.config.update("jax_compilation_cache_dir", ...)``) is kept;
- else ``$XDG_CACHE_HOME/jaxdem/xla`` (default ``~/.cache/jaxdem/xla``).

Entries are keyed by the program, the JAX/XLA version, the device and the flags, so a stale one is
never used; deleting the directory is always safe. Every program is stored (``MIN_COMPILE_SECONDS`` = 0):
a run compiles some 150 small programs besides its chunk (insertion, analysis, the host's array work), and
reading them back is faster than compiling them again: the 30-sphere small case ran again in 7.2 s with
them cached against 8.7 s with only the programs of 0.5 s or more (medians of 4 interleaved runs, 2 cores).

Counting. ``CompileLog`` records every XLA compilation JAX reports through ``jax.monitoring``
(the function's name, seconds, and whether the persistent cache served it); ``log.since(mark)``
summarises those after a mark: what ``summary.json`` reports as ``compiles``, ``compile_s``,
``compile_cache_hits`` and ``chunk_compiles`` (compilations of the time-step chunk itself, the
expensive one, named ``CHUNK_NAME``).
"""
from __future__ import annotations

import os
import threading

import jax

CHUNK_NAME = "dem_chunk"  # the jitted loop of steps (device/engine.py names its function so)
MIN_COMPILE_SECONDS = 0.0  # store every compiled program (see the module docstring)
_OFF = ("", "0", "off", "none", "false", "no")


def default_cache_dir() -> str:
    """Where compiled XLA programs are kept between processes: $XDG_CACHE_HOME/jaxdem/xla (default ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdem", "xla")


def use_persistent_cache() -> str | None:
    """Turn JAX's persistent compilation cache on (see the module docstring for where); return its
    directory, or None when it is off. Call before the first compilation of the process."""
    chosen = os.environ.get("JAXDEM_CACHE_DIR")
    if chosen is not None and chosen.strip().lower() in _OFF:
        return None
    if chosen is None:
        chosen = jax.config.jax_compilation_cache_dir or default_cache_dir()
    chosen = os.path.abspath(os.path.expanduser(chosen))
    os.makedirs(chosen, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", chosen)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return chosen


class CompileLog:
    """Every XLA compilation of this process after ``install()``: (function name, seconds, from the
    persistent cache). One per process (``compile_log()``)."""

    _BACKEND = "/jax/core/compile/backend_compile_duration"
    _HIT = "/jax/compilation_cache/cache_hits"

    def __init__(self):
        self.records: list[tuple[str, float, bool]] = []
        self._hit = threading.local()

    def install(self):
        """Start listening to JAX's compilation events (process-wide)."""
        jax.monitoring.register_event_listener(self._on_event)
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)

    def _on_event(self, event, **_):
        if event == self._HIT:  # reported inside the compilation it serves, before that one's duration
            self._hit.pending = True

    def _on_duration(self, event, seconds, **kwargs):
        if event == self._BACKEND:
            hit = getattr(self._hit, "pending", False)
            self._hit.pending = False
            self.records.append((str(kwargs.get("fun_name", "?")), float(seconds), hit))

    def mark(self) -> int:
        """The number of records so far (``since(mark)`` then gives the compilations after it)."""
        return len(self.records)

    def since(self, mark: int = 0) -> dict:
        """Compilations after ``mark``: compiles (by XLA, not served by the cache), compile_s (their
        seconds), compile_cache_hits, chunk_compiles (of CHUNK_NAME, by XLA)."""
        recs = self.records[mark:]
        real = [r for r in recs if not r[2]]
        return {"compiles": len(real), "compile_s": round(sum(r[1] for r in real), 3),
                "compile_cache_hits": sum(r[2] for r in recs),
                "chunk_compiles": sum(1 for r in real if CHUNK_NAME in r[0])}


_LOG = None


def compile_log() -> CompileLog:
    """This process's CompileLog (installed on first use)."""
    global _LOG
    if _LOG is None:
        _LOG = CompileLog()
        _LOG.install()
    return _LOG
