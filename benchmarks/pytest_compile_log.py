"""A pytest plugin that logs each test's wall time and XLA compilations (not a test; for finding what
makes the suite slow).

    PYTHONPATH=benchmarks COMPILELOG=/tmp/compile.jsonl JAX_COMPILATION_CACHE_DIR=/tmp/empty_cache \\
        .venv/bin/python -m pytest -n 2 --dist loadgroup -p pytest_compile_log

One JSON line per test: wall seconds (setup + call + teardown), backend compile seconds and count (as
``jax.monitoring`` reports them in the test's own process; compilations in subprocesses are not seen),
trace seconds: how much of the suite's test time is compilation.
"""
import collections
import json
import os
import time

import jax.monitoring as monitoring
import pytest

_seconds = collections.defaultdict(float)
_count = collections.Counter()


def _on_duration(event, duration, **_):
    _seconds[event] += duration
    _count[event] += 1


monitoring.register_event_duration_secs_listener(_on_duration)
_BACKEND = "/jax/core/compile/backend_compile_duration"
_TRACE = "/jax/core/compile/jaxpr_trace_duration"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _seconds.clear()
    _count.clear()
    start = time.time()
    yield
    record = {"test": item.nodeid, "wall": round(time.time() - start, 1),
              "backend_compile_s": round(_seconds[_BACKEND], 1), "compiles": _count[_BACKEND],
              "trace_s": round(_seconds[_TRACE], 1)}
    with open(os.environ.get("COMPILELOG", "compile_log.jsonl"), "a") as f:
        f.write(json.dumps(record) + "\n")
