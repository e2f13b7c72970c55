"""Several processes (on one host or many) in one sweep: JAX's distributed runtime from the command
line or the environment, which members each process runs, and the barriers between them.

``jaxdem sweep CASE --coordinator HOST:PORT --num-processes P --process-id K`` (or the environment
variables ``JAXDEM_COORDINATOR``, ``JAXDEM_NUM_PROCESSES``, ``JAXDEM_PROCESS_ID``) calls
``jax.distributed.initialize`` (on CPUs with gloo collectives) before any other JAX work. Every batch
of the sweep is split into P contiguous shares; process K runs share K as one vmapped batch on its
local devices and writes only those members' run directories. Process 0 prepares the sweep directory
before the others start and writes ``sweep.json``, ``sweep_stats.json`` and the sweep figures once every
process has finished; the processes must therefore see one file system (a shared one across hosts).
"""
from __future__ import annotations

import dataclasses
import os

import jax
from jax.experimental import multihost_utils

from jaxdem.host.config import ConfigError


@dataclasses.dataclass(frozen=True)
class ProcessGroup:
    """This process's place among the processes of a run: ``index`` in 0 .. ``count`` - 1."""

    index: int = 0
    count: int = 1

    @property
    def leader(self) -> bool:
        """The process that prepares and summarises (writes sweep.json)."""
        return self.index == 0


ONE_PROCESS = ProcessGroup()


def _from_environment(value, name, kind):
    if value is not None:
        return value
    text = os.environ.get(name)
    if text is None or text == "":
        return None
    try:
        return kind(text)
    except ValueError:
        raise ConfigError(f"environment variable {name} = {text!r} is not allowed: must be "
                          f"{'an integer' if kind is int else 'HOST:PORT'}") from None


def check_processes(coordinator=None, num_processes=None, process_id=None):
    """The validated (coordinator, num_processes, process_id), each from its argument or else the
    environment (JAXDEM_COORDINATOR, JAXDEM_NUM_PROCESSES, JAXDEM_PROCESS_ID); None when no process
    group is asked for. ConfigError names what is wrong and what is allowed."""
    coordinator = _from_environment(coordinator, "JAXDEM_COORDINATOR", str)
    num_processes = _from_environment(num_processes, "JAXDEM_NUM_PROCESSES", int)
    process_id = _from_environment(process_id, "JAXDEM_PROCESS_ID", int)
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if not any(given):
        return None
    if not all(given):
        missing = [n for n, g in zip(("--coordinator", "--num-processes", "--process-id"), given) if not g]
        raise ConfigError(f"a run over several processes needs --coordinator, --num-processes and --process-id; "
                          f"missing: {', '.join(missing)}")
    host, sep, port = coordinator.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--coordinator {coordinator!r} is not allowed: give HOST:PORT, e.g. 127.0.0.1:12345")
    if num_processes < 1:
        raise ConfigError(f"--num-processes {num_processes} is not allowed: must be an integer >= 1")
    if not 0 <= process_id < num_processes:
        raise ConfigError(f"--process-id {process_id} is not allowed: must be 0 to {num_processes - 1} "
                          f"(--num-processes {num_processes})")
    return coordinator, num_processes, process_id


def initialize(coordinator=None, num_processes=None, process_id=None) -> ProcessGroup:
    """Start JAX's distributed runtime when a process group is asked for (``check_processes``) and
    return this process's place in it; ``ONE_PROCESS`` otherwise. Call before any other JAX work."""
    checked = check_processes(coordinator, num_processes, process_id)
    if checked is None or checked[1] == 1:
        return ONE_PROCESS
    coordinator, num_processes, process_id = checked
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # collectives of CPU devices across processes
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    return ProcessGroup(index=jax.process_index(), count=jax.process_count())


def share(items, group: ProcessGroup):
    """This process's contiguous share of ``items`` (shares differ in length by at most one; the
    first ``len(items) % count`` processes take one more)."""
    n, p = len(items), group.count
    size, extra = divmod(n, p)
    start = group.index * size + min(group.index, extra)
    return list(items[start:start + size + (1 if group.index < extra else 0)])


def barrier(name: str, group: ProcessGroup) -> None:
    """Wait until every process of the group has reached the barrier ``name`` (no-op for one process)."""
    if group.count > 1:
        multihost_utils.sync_global_devices(name)
