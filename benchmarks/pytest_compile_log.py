"""A pytest plugin that logs each test's wall time and XLA compilations (not a test; for finding what
makes the suite slow).

    PYTHONPATH=benchmarks COMPILELOG=/tmp/compile.jsonl JAX_COMPILATION_CACHE_DIR=/tmp/empty_cache \\
        .venv/bin/python -m pytest -n 2 --dist loadgroup -p pytest_compile_log

One JSON line per test: its worker, start (epoch seconds) and wall seconds (setup + call + teardown), backend compile seconds and count (as
``jax.monitoring`` reports them in the test's own process; compilations in subprocesses are not seen),
trace seconds: how much of the suite's test time is compilation; and the programs compiled (by name, with
their seconds, from JAX's compile log), so a test that compiles one program twice shows.
"""
import collections
import json
import logging
import os
import re
import time

import jax

import jax.monitoring as monitoring
import pytest

_seconds = collections.defaultdict(float)
_count = collections.Counter()


def _on_duration(event, duration, **_):
    _seconds[event] += duration
    _count[event] += 1


monitoring.register_event_duration_secs_listener(_on_duration)
_programs = []
_FINISHED = re.compile(r"Finished XLA compilation of (.+) in ([0-9.e-]+) sec")


class _ProgramLog(logging.Handler):
    def emit(self, record):
        m = _FINISHED.search(record.getMessage())
        if m and float(m.group(2)) >= 0.5:  # the programs that cost; the many small eager ones are summed above
            _programs.append([m.group(1), round(float(m.group(2)), 1)])


jax.config.update("jax_log_compiles", True)
for _name in ("jax._src.dispatch", "jax._src.interpreters.pxla", "jax._src.pjit"):
    _logger = logging.getLogger(_name)
    _logger.addHandler(_ProgramLog())
    _logger.propagate = False  # the log lines go to the record, not to the test's output
_BACKEND = "/jax/core/compile/backend_compile_duration"
_TRACE = "/jax/core/compile/jaxpr_trace_duration"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _seconds.clear()
    _count.clear()
    _programs.clear()
    start = time.time()
    yield
    record = {"test": item.nodeid, "worker": os.environ.get("PYTEST_XDIST_WORKER", "main"),
              "start": round(start, 1), "wall": round(time.time() - start, 1),
              "backend_compile_s": round(_seconds[_BACKEND], 1), "compiles": _count[_BACKEND],
              "trace_s": round(_seconds[_TRACE], 1), "programs": list(_programs)}
    with open(os.environ.get("COMPILELOG", "compile_log.jsonl"), "a") as f:
        f.write(json.dumps(record) + "\n")
