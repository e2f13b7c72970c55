"""Bed analysis: profiles conserve volume, superquadric slabs, coordination, clusters, the bed."""
import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components
from scipy.special import gamma as G

import jaxdem  # noqa: F401
from jaxdem.analysis import (bed_mask, cluster_size_distribution, cluster_sizes, connected_components,
                             coordination_numbers, packing_profile)
from jaxdem.shapes.superquadric import superquadric_volume
from jaxdem.state import random_orientations

CUBE = (1.5e-6, 1.5e-6, 1.5e-6, 8.0, 8.0)


def test_profiles_integrate_to_the_total_particle_volume():
    rng = np.random.default_rng(0)
    lx = ly = 30e-6
    n = 300
    x = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(3e-6, 80e-6, n)])
    r = rng.uniform(1e-6, 2e-6, n)
    z, phi = packing_profile(x, r, lx, ly, 6e-6, 0.0, 90e-6)
    total = np.sum(phi) * lx * ly * 6e-6
    assert total == pytest.approx(np.sum(4 / 3 * np.pi * r**3), rel=1e-9)
    shape = np.tile(CUBE, (n, 1))
    shape[::3] = [1.82e-6, 1.82e-6, 1.82e-6, 2.0, 2.0]  # mixed: every third a sphere
    r_mixed = np.where(np.arange(n) % 3 == 0, 1.82e-6, 1.0)
    z, phi = packing_profile(x, r_mixed, lx, ly, 6e-6, 0.0, 90e-6, shape=shape,
                             orientation=random_orientations(n, rng))
    v_cube = float(superquadric_volume(*CUBE))
    expect = np.sum(np.where(np.arange(n) % 3 == 0, 4 / 3 * np.pi * 1.82e-6**3, v_cube))
    assert np.sum(phi) * lx * ly * 6e-6 == pytest.approx(expect, rel=1e-6)


def test_superquadric_slab_split_matches_the_cross_section_integral():
    """An axis-aligned n = 8 cube straddling slab edges: the quadrature split vs the integral of
    the superellipse area A(z) = 4ab s^(2/n) Gamma(1+1/n)^2 / Gamma(1+2/n), s = 1 - |z/c|^n."""
    a, _, c, n1, _ = CUBE
    zc = 4.1e-6
    edges_h = 2e-6
    z, phi = packing_profile(np.array([[5e-6, 5e-6, zc]]), [1.0], 10e-6, 10e-6, edges_h, 0.0, 8e-6,
                             shape=np.array([CUBE]), orientation=np.array([[1.0, 0, 0, 0]]))
    got = phi * 100e-12 * edges_h
    t = np.linspace(-c, c, 200001)
    area = 4 * a * a * np.clip(1 - np.abs(t / c) ** n1, 0, None) ** (2 / n1) * G(1 + 1 / n1) ** 2 / G(1 + 2 / n1)
    want = []
    for lo in np.arange(0.0, 8e-6, edges_h):
        m = (t + zc >= lo) & (t + zc < lo + edges_h)
        want.append(np.trapezoid(np.where(m, area, 0.0), t))
    want = np.array(want)
    assert np.sum(want) == pytest.approx(float(superquadric_volume(*CUBE)), rel=1e-4)
    np.testing.assert_allclose(got, want, atol=0.01 * np.sum(want))


def brute_force_coordination(x, r, lx, ly, tol):
    d = x[:, None, :] - x[None, :, :]
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    d[..., 1] -= ly * np.round(d[..., 1] / ly)
    dist = np.linalg.norm(d, axis=-1)
    touch = dist <= (r[:, None] + r[None, :]) * (1 + tol)
    np.fill_diagonal(touch, False)
    return touch.sum(axis=1)


def test_coordination_equals_a_brute_force_count_with_periodic_images():
    rng = np.random.default_rng(1)
    lx, ly = 20e-6, 16e-6
    x = np.column_stack([rng.uniform(0, lx, 400), rng.uniform(0, ly, 400), rng.uniform(0, 40e-6, 400)])
    r = rng.uniform(1.5e-6, 2.3e-6, 400)
    got = coordination_numbers(x, r, lx, ly, tolerance=1e-3)
    np.testing.assert_array_equal(got, brute_force_coordination(x, r, lx, ly, 1e-3))
    assert got.max() >= 4


@pytest.mark.parametrize("seed", range(5))
def test_cluster_labels_equal_scipy_connected_components(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 3000))
    e = int(rng.integers(0, 2 * n))
    edges = rng.integers(0, n, size=(e, 2))
    labels = connected_components(n, edges)
    k, ref = scipy_components(coo_matrix((np.ones(e), (edges[:, 0], edges[:, 1])), shape=(n, n)), directed=False)
    assert len(np.unique(labels)) == k
    # the same partition: a one-to-one map between our labels and scipy's
    pairs = np.unique(np.column_stack([labels, ref]), axis=0)
    assert len(pairs) == k
    assert np.all(labels <= np.arange(n)) and np.all(labels[labels] == labels)  # the smallest member
    sizes = cluster_sizes(labels)
    assert sizes.sum() == n and np.all(np.diff(sizes) <= 0)
    s, frac = cluster_size_distribution(sizes)
    size_of_each = np.bincount(labels)[labels]  # the size of every particle's cluster, counted directly
    for size, f in zip(s, frac):
        assert f == pytest.approx(np.mean(size_of_each == size), abs=1e-12)


def test_a_chain_on_the_plate_is_bed_a_floating_cluster_is_not():
    r = 1e-6
    chain = np.array([[5e-6, 5e-6, r + 2 * r * k] for k in range(5)])  # touching, standing on z = 0
    cluster = np.array([[5e-6, 5e-6, 30e-6], [5e-6 + 2 * r, 5e-6, 30e-6]])  # touching each other only
    lone = np.array([[9.5e-6, 9.5e-6, 2.5 * r]])  # near the bottom but not on it
    x = np.vstack([chain, cluster, lone])
    mask = bed_mask(x, np.full(len(x), r), 20e-6, 20e-6, 0.0, tolerance=0.05)
    np.testing.assert_array_equal(mask, [True] * 5 + [False, False, False])
