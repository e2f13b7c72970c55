"""Contact sub-models registered by name, composed into a force model by a name like "jkr+vdw".

As in LAMMPS ``pair granular``, a force model is a choice per slot: one **normal** law (elastic
and adhesive force while the surfaces overlap) and any number of **non-bonded** laws (forces
across a gap). Each law is a small object declared in its own file under ``normal/`` or
``nonbonded/`` with ``register(...)``; every file in those folders is imported when the package
is, so adding a law is adding a file (see normal/dmt.py). A law's functions take the overlap
delta [m] (> 0 in contact, < 0 a gap) and the pair's reduced properties ``props`` (any object
with the fields of ``force_model.PairProperties`` the law reads: r_eff, E_eff, gamma, d_min, d_max).

A model name is ``<normal>[+<non-bonded>...]``: "hertz", "jkr", "jkr+vdw", "dmt", "dmt+vdw".
"""
from __future__ import annotations

import dataclasses
from typing import Callable


@dataclasses.dataclass(frozen=True)
class NormalLaw:
    """A contact law acting while delta > 0.

    elastic(delta, props) -> (F_el [N], positive = repulsive; contact radius a [m]); only its
    values at delta > 0 are used (the contact breaks at delta = 0).
    pull_off(props) -> F_c [N]: enters the Coulomb limit mu |F_el + 2 F_c| (0 without adhesion).
    energy(delta, props) -> U [J] with dU/d delta = F_el, U = 0 for delta <= 0 (None: not given;
    the pair-potential calibration needs it).
    """

    name: str
    elastic: Callable
    pull_off: Callable
    adhesive: bool
    doc: str
    energy: Callable | None = None


@dataclasses.dataclass(frozen=True)
class NonBondedLaw:
    """A force between surfaces near or in contact, whatever the normal law.

    attraction(delta, props) -> magnitude [N] (>= 0) pulling the surfaces together;
    energy(delta, props) -> U [J], zero beyond the range, dU/d delta = -attraction;
    reach(d_max) -> how far beyond touching it acts [m] (sets the neighbour cut-off).
    """

    name: str
    attraction: Callable
    energy: Callable
    reach: Callable
    doc: str


@dataclasses.dataclass(frozen=True)
class RollingLaw:
    """A torque resisting the relative rolling of two bodies in contact.

    torque(omega_rel, n, r_eff, load, mu_r, inv_inertia, dt, in_contact) -> (P, 3) torque on i [N m]
    (on j: the negative): omega_rel = omega_i - omega_j [rad/s], n the contact normal, load the normal
    load of the Coulomb limit [N], mu_r the rolling friction coefficient [-], inv_inertia = 1/I_i + 1/I_j.
    """

    name: str
    torque: Callable
    doc: str


NORMAL_LAWS: dict[str, NormalLaw] = {}
NONBONDED_LAWS: dict[str, NonBondedLaw] = {}
ROLLING_LAWS: dict[str, RollingLaw] = {}
NO_ROLLING = "none"  # the force model's rolling law when rolling is not resisted


def register(law):
    """Add a NormalLaw, NonBondedLaw or RollingLaw under its name (a name may be registered once)."""
    table = {NormalLaw: NORMAL_LAWS, NonBondedLaw: NONBONDED_LAWS, RollingLaw: ROLLING_LAWS}[type(law)]
    if law.name in NORMAL_LAWS or law.name in NONBONDED_LAWS or law.name in ROLLING_LAWS or law.name == NO_ROLLING:
        raise ValueError(f"a contact law named {law.name!r} is already registered")
    if "+" in law.name:
        raise ValueError(f"a contact law's name may not contain '+': {law.name!r}")
    table[law.name] = law
    return law


def split_model(name: str) -> tuple[NormalLaw, tuple[NonBondedLaw, ...]]:
    """The laws of a model name "<normal>[+<non-bonded>...]"; ValueError naming what is allowed."""
    parts = [p.strip() for p in str(name).split("+")]
    head, rest = parts[0], parts[1:]
    if head not in NORMAL_LAWS:
        raise ValueError(f"force_model.model = {name!r}: {head!r} is not a normal contact law; "
                         f"a model is <normal>[+<non-bonded>...], normal one of {sorted(NORMAL_LAWS)}, "
                         f"non-bonded any of {sorted(NONBONDED_LAWS)}")
    for r in rest:
        if r not in NONBONDED_LAWS:
            raise ValueError(f"force_model.model = {name!r}: {r!r} is not a non-bonded law; "
                             f"after the normal law come any of {sorted(NONBONDED_LAWS)}")
    if len(set(rest)) != len(rest):
        raise ValueError(f"force_model.model = {name!r} names a non-bonded law twice")
    return NORMAL_LAWS[head], tuple(NONBONDED_LAWS[r] for r in rest)


def rolling_names() -> list[str]:
    """The rolling laws a force model may name ("none": rolling not resisted)."""
    return [NO_ROLLING] + sorted(ROLLING_LAWS)


def model_names() -> list[str]:
    """Every normal law alone and with each non-bonded law (the names `jaxdem keys` lists)."""
    names = []
    for n in NORMAL_LAWS:
        names.append(n)
        names.extend(f"{n}+{b}" for b in NONBONDED_LAWS)
    return names
