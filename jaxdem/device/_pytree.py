"""A small helper to declare frozen dataclasses as JAX pytrees.

Fields listed in ``static`` are metadata (hashed into the jit cache key,
e.g. capacities); all other fields are array leaves.
"""
import dataclasses

import jax


def pytree_dataclass(cls=None, *, static=()):
    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in static]
        meta = [n for n in names if n in static]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=meta)

    return wrap if cls is None else wrap(cls)


def replace(obj, **changes):
    return dataclasses.replace(obj, **changes)
