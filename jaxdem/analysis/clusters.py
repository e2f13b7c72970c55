"""Clusters: connected components of a contact graph (paper §4.2.2, Fig. 16), in JAX.

Labels by min-label propagation with pointer jumping: every node starts with its
own index; each sweep gives both ends of every edge the smaller of their labels
(segment minimum) and then replaces each label by its label's label. The
labels stop changing after O(log diameter) sweeps on a typical graph; the
final label of a component is its smallest node index.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


@jax.jit
def _components(edges, n_nodes_array):
    n = n_nodes_array.shape[0]
    i, j = edges[:, 0], edges[:, 1]

    def sweep(carry):
        labels, _ = carry
        low = jnp.minimum(labels[i], labels[j])
        new = labels.at[i].min(low).at[j].min(low)
        new = new[new]  # pointer jumping
        return new, jnp.any(new != labels)

    labels, _ = jax.lax.while_loop(lambda c: c[1], sweep, (jnp.arange(n), jnp.asarray(True)))
    return labels


def connected_components(n_nodes, edges):
    """Component label of each of n_nodes nodes (the smallest index in its component).

    edges: (E, 2) int pairs (undirected). Returns an int numpy array (n_nodes,).
    """
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    if n_nodes == 0:
        return np.zeros(0, np.int64)
    if len(edges) == 0:
        return np.arange(n_nodes)
    return np.asarray(_components(jnp.asarray(edges), jnp.zeros(n_nodes)))


def cluster_sizes(labels):
    """Sizes (particle counts) of the clusters given by ``labels``, largest first."""
    _, counts = np.unique(np.asarray(labels), return_counts=True)
    return np.sort(counts)[::-1]


def cluster_size_distribution(sizes, max_size=None):
    """(size s = 1..max_size, fraction of particles that belong to a cluster of size s)."""
    sizes = np.asarray(sizes, int)
    max_size = int(sizes.max()) if max_size is None and len(sizes) else (max_size or 1)
    s = np.arange(1, max_size + 1)
    mass = np.bincount(np.minimum(sizes, max_size), weights=np.minimum(sizes, max_size), minlength=max_size + 1)[1:]
    return s, mass / max(mass.sum(), 1.0)
