"""Ctrl-C (SIGINT) on the host: a request to stop at the next safe point, not an exception anywhere.

While ``deferred()`` is active (the whole of ``jaxdem run``/``sweep``/``demo``, from before JAX is
imported; the driver's loop in library use), the first Ctrl-C only sets a flag, which the driver
reads between chunks (and before its first one) to write a checkpoint and stop; a second Ctrl-C
raises ``KeyboardInterrupt`` at once. A ``KeyboardInterrupt`` raised inside JAX's start-up (a garbage
collector callback) would be swallowed there and the run would go on; a flag is not lost.
"""
from __future__ import annotations

import contextlib
import signal
import sys
import threading

_state = {"requested": False, "depth": 0}


def _handler(signum, frame):
    if _state["requested"]:
        raise KeyboardInterrupt
    _state["requested"] = True
    print("\ninterrupt: stopping at the next chunk boundary, with a checkpoint once the run has started "
          "(Ctrl-C again to stop at once)", file=sys.stderr, flush=True)


def requested() -> bool:
    """True once Ctrl-C was pressed inside ``deferred()``."""
    return _state["requested"]


def stop_if_requested():
    """KeyboardInterrupt if Ctrl-C was pressed (a safe point: nothing is half done)."""
    if _state["requested"]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred():
    """Within the block Ctrl-C asks to stop (``requested``) instead of raising; nested blocks share one
    request, which the outermost clears when it ends. Only in the main thread (signals arrive there)."""
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, _handler) if main and _state["depth"] == 0 else None
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        if _state["depth"] == 0:
            _state["requested"] = False
            if old is not None:
                signal.signal(signal.SIGINT, old)
