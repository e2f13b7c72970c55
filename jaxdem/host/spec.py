"""The typed case spec: a validated case, immutable, with every placeholder resolved once.

``config.validate`` (and so ``load_case``) returns a ``CaseSpec``: its sections are read as
attributes or items (``spec.material.surface_energy`` or ``spec["material"]["surface_energy"]``),
nothing in it can be changed, and ``spec.resolved`` holds what the words and defaults stand for
(time step, radii, the top of the at-once region, the factory, the stream interval, the reach),
computed once when the case is validated. A variant of a case (a sweep member, a calibration run)
is derived with ``config.replace(spec, {"material.surface_energy": 0.004})``, which validates the
changed values again (no TOML text in between). The words ("top", "auto") stay in the sections, so a
stored case reads as it was written.
"""
from __future__ import annotations

import dataclasses


class _Frozen(dict):
    """A dict that cannot change after it is made; keys are also attributes."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a validated case cannot be changed: derive a new one with "
                        "jaxdem.host.config.replace(case, {'section.key': value})")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse

    def __getattr__(self, key):
        try:
            return self[key]
        except KeyError:
            raise AttributeError(f"{type(self).__name__} has no key {key!r}; it has {sorted(self)}") from None

    def __setattr__(self, key, value):
        self._refuse()

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return (_rebuild, (type(self), dict(self), self.__dict__.copy()))


def _rebuild(cls, values, attrs):
    obj = cls(values)
    obj.__dict__.update(attrs)
    return obj


class Section(_Frozen):
    """One [section] of a validated case: key -> value (lists become tuples)."""


@dataclasses.dataclass(frozen=True)
class Resolved:
    """What a case's words and defaults stand for, resolved once at validation [SI units]."""

    dt: float  # the time step: run.dt, or dt_fraction x Rayleigh time ("auto")
    rayleigh_time: float
    radius: float  # volume-equivalent radius (the sphere radius for spheres); sizes: of the mean-volume particle
    bounding_radius: float  # sizes: the largest particle's
    half_size: float  # largest half-axis (slab height of the profiles is 2 x 2 x this)
    particle_volume: float  # sizes: the mean by number
    particle_mass: float
    insertion_top: float  # z_max of the at-once region ("top": lz)
    factory: tuple | None  # (z_low, z_high) of the stream factory; None for at-once
    stream_interval: float | None  # time between stream batches, whole chunks; None for at-once
    stream_interval_chunks: int | None
    interaction_range: float  # how far beyond touching surfaces interact (the force model's reach)
    list_reach: float  # neighbour-list reach: 2 x bounding radius + interaction range + skin
    steps: int  # time steps covering run.duration (rounded up to a whole step)
    chunks: int  # chunks of run.chunk_steps covering them (the last one stops at the last step)
    wall_motions: dict  # "floor", "lid" -> walls.Motion of the [floor] and [lid] sections
    size_range: tuple = None  # (smallest, largest) volume-equivalent diameter that can be drawn [m]
    tap_times: tuple = ()  # [tapping]: the taps' times and, last, the end of the last one's rest [s] (chunk boundaries)


class CaseSpec(_Frozen):
    """A validated case: section name -> Section, plus ``resolved`` (see the module docstring)."""

    resolved: Resolved

    def as_dict(self) -> dict:
        """A plain, mutable copy (lists for tuples), e.g. to validate a changed case."""
        return {s: thawed(kv) for s, kv in self.items()}


def freeze(case: dict, resolved: Resolved) -> CaseSpec:
    """The checked case frozen: each section a ``Section``; ``species`` (the [[species]] tables) a tuple of
    them, each ``material`` a Section."""
    spec = CaseSpec({s: _frozen(kv) for s, kv in case.items()})
    spec.__dict__["resolved"] = resolved
    return spec


def _frozen(v):
    if isinstance(v, dict):
        return Section({k: _frozen(x) for k, x in v.items()})
    return tuple(_frozen(x) for x in v) if isinstance(v, (list, tuple)) else v


def thawed(v):
    """A frozen spec value as plain Python (dicts and lists), for TOML and JSON."""
    if isinstance(v, dict):
        return {k: thawed(x) for k, x in v.items()}
    return [thawed(x) for x in v] if isinstance(v, (list, tuple)) else v
