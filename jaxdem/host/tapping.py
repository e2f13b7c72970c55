"""Taps of the column after its pour (the case's ``[tapping]`` section), applied on the host between chunks.

A tapped-density tester (USP <616>, ISO 787-11) lifts the cylinder and lets it fall a height h onto its
base: during the fall the container and the powder fall together (no relative motion), and when the
container stops, every particle is still moving down at v = sqrt(2 g h) relative to it. In the
container's frame, which is the simulation's, a tap is that: every active particle's velocity
changes by -v along z at the tap's time, and the bed then rests under gravity until the next tap.
The free fall itself (25 ms for 3 mm, ~10^6 steps here) is not simulated: in it the bed is weightless
and only relaxes its elastic load. Taps fall on chunk boundaries (``case.resolved.tap_times``); the bed is
measured (a snapshot) just before each tap and once the last tap's rest is over.
"""
from __future__ import annotations

import math

import jax.numpy as jnp

from jaxdem.device._pytree import replace


def tap_speed_of(case) -> float:
    """The particles' speed relative to the container when it stops [m/s]: sqrt(2 g h)."""
    return math.sqrt(2.0 * abs(case["domain"]["gravity"][2]) * case["tapping"]["height"])


def tap_chunks_of(case) -> dict:
    """{chunk boundary k: tap number} of the case's measurements (chunk k starts at k x chunk_steps x dt):
    0 .. taps - 1 before each tap, ``taps`` at the end of the last tap's rest (no tap there)."""
    chunk = case["run"]["chunk_steps"] * case.resolved.dt
    return {round(t / chunk): i for i, t in enumerate(case.resolved.tap_times)}


def tap(state, speed):
    """The state after a tap: every active particle's velocity changed by -speed along z [m/s]."""
    p = state.particles
    kick = jnp.where(p.active, speed, 0.0)
    return replace(state, particles=replace(p, velocity=p.velocity.at[:, 2].add(-kick)))
