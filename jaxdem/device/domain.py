"""The simulation domain: periodic in x and y, walls as contact partners (``walls.Wall``).

x in [0, Lx), y in [0, Ly) with minimum-image displacements. Its walls default to the paper's floor at
z = z_bottom (adhesive: JKR and van der Waals) and lid at z = z_top (contact only, paper §4.1.1),
fixed; ``walls`` gives others (moving ones: ``walls.Motion``). A fully periodic box has none.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from jaxdem.device.walls import floor_and_lid


@dataclasses.dataclass(frozen=True)
class Domain:
    """Box lengths [m]. Hashable: it is a static argument of the jitted step."""

    lx: float
    ly: float
    z_bottom: float = 0.0
    z_top: float = 1.0
    periodic_z: bool = False  # True only for fully periodic test boxes (no walls)
    walls: tuple | None = None  # the walls (``walls.Wall``); None: the fixed floor and lid at z_bottom, z_top

    @property
    def wall_list(self) -> tuple:
        """The domain's walls: ``walls``, or the paper's fixed floor and lid (none when periodic in z)."""
        if self.periodic_z:
            return ()
        return floor_and_lid(self.z_bottom, self.z_top) if self.walls is None else tuple(self.walls)

    @property
    def height(self):
        """z_top - z_bottom [m]."""
        return self.z_top - self.z_bottom

    @property
    def lengths(self):
        """(lx, ly, height) [m]."""
        return (self.lx, self.ly, self.height)

    def displacement(self, r_i, r_j):
        """r_j - r_i with the minimum image in x and y (and z if periodic_z) [m]."""
        d = r_j - r_i
        L = jnp.array(self.lengths)
        periodic = jnp.array([True, True, self.periodic_z])
        return jnp.where(periodic, d - L * jnp.round(d / L), d)

    def wrap(self, position):
        """Map positions into [0, Lx) x [0, Ly) (and [z_bottom, z_top) if periodic_z)."""
        # on the (..., 3) array at once (one kernel; column by column, XLA ran one for each and one to stack)
        low = jnp.array([0.0, 0.0, self.z_bottom])
        wrapped = low + jnp.mod(position - low, jnp.array(self.lengths))
        return jnp.where(jnp.array([True, True, self.periodic_z]), wrapped, position)
