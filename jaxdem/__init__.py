"""jaxdem: a differentiable discrete element method in JAX for fine, cohesive powders.

Importing the package switches JAX to float64 (positions span 40 mm while
overlaps are 1e-8 m). Units are SI throughout.
"""
import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from jaxdem.device.materials import Material, PAPER_MATERIAL  # noqa: E402,F401
