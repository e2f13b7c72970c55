"""jaxdem: a differentiable discrete element method in JAX for fine, cohesive powders.

Importing the package switches JAX to float64 (positions span 40 mm while
overlaps are 1e-8 m). Units are SI throughout.

JAX itself is not imported here: if it is not imported yet, ``JAX_ENABLE_X64=1`` is set for it to
read when it is (so ``jaxdem`` and ``jaxdem-calibrate`` start their interrupt handling before the
second or two that importing JAX takes); if it is, float64 is switched on in its config.
"""
import os as _os
import sys as _sys

if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"


def __getattr__(name):
    if name in ("Material", "PAPER_MATERIAL"):  # jaxdem.Material: the material properties (paper Table 1)
        from jaxdem.device import materials
        return getattr(materials, name)
    if name == "jit":  # jaxdem.jit: jax.jit with the XLA options jaxdem compiles its own programs with
        from jaxdem.device import compiler
        return compiler.jit
    raise AttributeError(f"module 'jaxdem' has no attribute {name!r}")
