"""Walls: flat planes the particles touch, each a contact partner with a prescribed motion.

A ``Wall`` is a plane through ``point`` with the unit ``normal`` pointing into the domain (the side the
particles are on), a flag saying whether the non-bonded laws (van der Waals) act across it, and a
``Motion``: the wall's displacement s(t) [m] along its normal (positive: into the domain) as a function
of the time t [s], evaluated inside the compiled step. Its point at time t is point + s(t) normal, its
velocity s'(t) normal. Walls are static settings (hashable, part of the ``Domain``): a wall that moves
is compiled with its motion's numbers.

Motions (``Motion.kind``), with t' = t - start:

    fixed       s = 0
    velocity    s = speed t' for 0 <= t' <= stop - start, then the wall stays where it got to
    sinusoid    s = amplitude [1 - cos(2 pi frequency t')] / 2 until ``stop``: from rest at its place
                up to ``amplitude`` into the domain and back, ``frequency`` times a second
    taps        ``taps`` taps, one every 1 / frequency: each lifts the wall by ``amplitude`` at a
                constant speed over ``lift_time``, then drops it in free fall under ``drop_gravity``
                (impact speed sqrt(2 g amplitude)) back to its place, where it rests until the next
                (the tap of a tapped-density tester: USP <616>, ISO 787-11)

Before ``start`` every wall is at its place. The paper's column has two walls (``floor_and_lid``): the
floor at z = 0, normal +z, adhesive; the lid at z = lz, normal -z, contact only.
"""
from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

MOTIONS = ("fixed", "velocity", "sinusoid", "taps")


@dataclasses.dataclass(frozen=True)
class Motion:
    """A wall's prescribed displacement along its normal (module docstring); SI units."""

    kind: str = "fixed"
    speed: float = 0.0  # velocity: [m/s] along the normal (positive: into the domain)
    amplitude: float = 0.0  # sinusoid: peak displacement [m]; taps: lift height [m]
    frequency: float = 0.0  # sinusoid: oscillations per second; taps: taps per second [1/s]
    start: float = 0.0  # [s]
    stop: float = math.inf  # velocity, sinusoid: the motion ends here [s] (the wall stays where it is)
    lift_time: float = 0.0  # taps: duration of the lift [s]
    taps: int = 0  # taps: how many
    drop_gravity: float = 9.81  # taps: the drop's free-fall acceleration [m/s^2]

    def __post_init__(self):
        if self.kind not in MOTIONS:
            raise ValueError(f"wall motion {self.kind!r} is not allowed: one of {list(MOTIONS)}")

    @property
    def moves(self) -> bool:
        """True unless the wall is fixed."""
        return self.kind != "fixed"

    def at(self, t):
        """(s(t) [m], s'(t) [m/s]) at the time t [s] (a traced scalar)."""
        t = jnp.asarray(t, jnp.float64)
        tp = t - self.start
        if self.kind == "velocity":
            moving = (tp >= 0) & (t <= self.stop)
            s = self.speed * jnp.clip(tp, 0.0, self.stop - self.start)
            return s, jnp.where(moving, self.speed, 0.0)
        if self.kind == "sinusoid":
            w = 2.0 * math.pi * self.frequency
            end = self.stop - self.start
            tc = jnp.clip(tp, 0.0, end)
            s = 0.5 * self.amplitude * (1.0 - jnp.cos(w * tc))
            return s, jnp.where((tp >= 0) & (tp <= end), 0.5 * self.amplitude * w * jnp.sin(w * tc), 0.0)
        if self.kind == "taps":
            period = 1.0 / self.frequency
            k = jnp.floor(tp / period)
            tau = tp - k * period  # time into the current tap
            on = (tp >= 0) & (k < self.taps)
            fall = tau - self.lift_time
            t_fall = math.sqrt(2.0 * self.amplitude / self.drop_gravity)
            lifting = tau < self.lift_time
            falling = ~lifting & (fall < t_fall)
            s = jnp.where(lifting, self.amplitude * tau / self.lift_time,
                          jnp.where(falling, self.amplitude - 0.5 * self.drop_gravity * fall ** 2, 0.0))
            v = jnp.where(lifting, self.amplitude / self.lift_time, jnp.where(falling, -self.drop_gravity * fall, 0.0))
            return jnp.where(on, s, 0.0), jnp.where(on, v, 0.0)
        return 0.0, 0.0

    def tap_times(self):
        """The times [s] at which each tap's drop ends (the wall back at its place): when a tapped bed is
        read (``taps`` only)."""
        if self.kind != "taps":
            return []
        drop = math.sqrt(2.0 * self.amplitude / self.drop_gravity)
        return [self.start + k / self.frequency + self.lift_time + drop for k in range(self.taps)]


@dataclasses.dataclass(frozen=True)
class Wall:
    """A plane wall (module docstring): ``point`` (3,) [m] at t = 0 and ``normal`` (3,) unit, into the domain."""

    name: str
    point: tuple
    normal: tuple
    attracts: bool = False
    motion: Motion = Motion()

    @property
    def z_facing(self):
        """+1 (faces up: a floor) or -1 (faces down: a lid) for a horizontal wall, else None."""
        if tuple(self.normal[:2]) == (0.0, 0.0) and abs(self.normal[2]) == 1.0:
            return 1 if self.normal[2] > 0 else -1
        return None

    def position_at(self, t):
        """(the wall's point at the time t [m], its velocity [m/s]), each (3,); a fixed wall's are constants."""
        if not self.motion.moves:
            return jnp.asarray(self.point), jnp.zeros(3)
        s, v = self.motion.at(t)
        n = jnp.asarray(self.normal)
        return jnp.asarray(self.point) + s * n, v * n


def floor_and_lid(z_bottom: float, z_top: float, floor: Motion = Motion(), lid: Motion = Motion()):
    """The paper's two walls: an adhesive floor at ``z_bottom`` facing up and a contact-only lid at
    ``z_top`` facing down, with the given motions."""
    return (Wall("floor", (0.0, 0.0, float(z_bottom)), (0.0, 0.0, 1.0), attracts=True, motion=floor),
            Wall("lid", (0.0, 0.0, float(z_top)), (0.0, 0.0, -1.0), attracts=False, motion=lid))
