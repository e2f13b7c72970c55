"""Size distributions: what is drawn against the stated distribution, cases that use one (placement by true
size, the time step from the smallest particle, the stream's mass flow), their errors, and a bed of two
sizes (ratio 5) through the cell list against every pair listed."""
import math

import numpy as np
import pytest

from helpers import R, SMALL_CASE
from jaxdem.host.config import ConfigError, load_case
from jaxdem.host.size_distribution import Lognormal, SizeClasses, volume_quantiles

N_DRAWN = 40_000  # sizes drawn per check: the relative error of a median or a mean is ~1 %/sqrt(N/10^4)


def _case(extra, count=60, **swap):
    text = SMALL_CASE.replace("count = 30", f"count = {count}\n" + extra)
    for a, b in swap.items():
        text = text.replace(a, b)
    return load_case(text, is_text=True)


def test_a_lognormal_draws_its_median_spread_and_bounds_on_either_basis():
    rng = np.random.default_rng(0)
    # number basis, bounds far out: the sample's median and ln-spread are the stated ones
    dist = Lognormal(3e-6, 1.6, "number", 3e-6 / 1.6**5, 3e-6 * 1.6**5)
    d = dist.sample(N_DRAWN, rng)
    assert abs(np.median(d) / 3e-6 - 1) < 0.02
    assert abs(np.std(np.log(d)) / math.log(1.6) - 1) < 0.02
    # volume basis, bounds far out: Hatch-Choate, the number median is d50 exp(-3 ln(gsd)^2)
    d = Lognormal(3e-6, 1.6, "volume", 3e-6 / 1.6**8, 3e-6 * 1.6**8).sample(N_DRAWN, rng)
    assert abs(np.median(d) / (3e-6 * math.exp(-3 * math.log(1.6) ** 2)) - 1) < 0.02
    assert abs(volume_quantiles(d)[1] / 3e-6 - 1) < 0.05  # the volume median: a few large ones weigh
    # volume basis truncated at gsd^(-/+2.5) (symmetric on the volume basis): d50 is the volume's median, the
    # mean volume the closed form's
    dist = Lognormal(3e-6, 1.6, "volume", 3e-6 / 1.6**2.5, 3e-6 * 1.6**2.5)
    d = dist.sample(N_DRAWN, rng)
    assert d.min() >= dist.lo and d.max() <= dist.hi
    assert abs(volume_quantiles(d)[1] / 3e-6 - 1) < 0.02
    assert abs(np.mean(math.pi / 6 * d**3) / dist.mean_volume - 1) < 0.02


def test_a_size_table_draws_its_volume_fractions():
    table = SizeClasses(((1e-6, 2e-6), (2e-6, 4e-6), (4e-6, 5e-6)), (30.0, 70.0, 0.0))  # percent, normalised
    d = table.sample(N_DRAWN, np.random.default_rng(1))
    assert d.min() >= 1e-6 and d.max() < 4e-6 and table.support == (1e-6, 4e-6)
    v = d**3
    assert abs(v[d < 2e-6].sum() / v.sum() - 0.3) < 0.01
    assert abs(np.mean(math.pi / 6 * v) / table.mean_volume - 1) < 0.02


def test_volume_quantiles_weigh_by_volume():
    d = np.r_[np.full(999, 1e-6), np.full(1, 10e-6)]  # one large particle holds half the volume
    assert volume_quantiles(d, (0.4, 0.6)) == (1e-6, 10e-6)


def test_a_lognormal_sphere_case_places_true_sizes_and_steps_with_the_smallest():
    from jaxdem.device.materials import rayleigh_time
    from jaxdem.host.estimates import derived_quantities
    from jaxdem.host.initial_state import initial_particles, particle_sizes_of
    case = _case('size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.5\nsize_min = 1.5e-6\nsize_max = 6e-6')
    m = case["material"]
    assert case.resolved.dt == pytest.approx(0.2 * rayleigh_time(0.75e-6, m["density"], m["youngs_modulus"],
                                                                 m["poisson_ratio"]), rel=1e-12)
    assert case.resolved.bounding_radius == 3e-6  # the largest size sets the reach
    p = initial_particles(case)
    r, x = np.asarray(p.radius), np.asarray(p.position)
    np.testing.assert_allclose(2 * r, particle_sizes_of(case), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(p.mass), m["density"] * 4 / 3 * math.pi * r**3, rtol=1e-12)
    d = x[:, None] - x[None]
    d[..., :2] -= np.round(d[..., :2] / 24e-6) * 24e-6
    gap = np.linalg.norm(d, axis=-1) - r[:, None] - r[None] + np.eye(len(r))
    assert gap.min() >= 0 and r.max() / r.min() > 2  # overlap-free by true size, sizes spread
    info = derived_quantities(case)
    d10, d50, d90 = (float(v) for v in info["d10 / d50 / d90 by volume of the particles [m]"].split(" / "))
    assert d10 < d50 < d90 and 1.5e-6 <= d10 and d90 <= 6e-6
    assert info["time step set by the smallest size [m]"] == 1.5e-6


def test_a_lognormal_superquadric_case_scales_the_shape_and_places_by_true_shape():
    from jaxdem.device.shapes.superquadric import obb_overlap, volume_equivalent_radius
    from jaxdem.device.quaternion import quaternion_to_matrix
    from jaxdem.host.initial_state import initial_particles, particle_sizes_of
    case = _case('shape = "superquadric"\na = 2e-6\nb = 1e-6\nc = 1e-6\nn1 = 4\nn2 = 4\n'
                 'size_distribution = "lognormal"\nd50 = 2.5e-6\ngsd = 1.4', count=50,
                 **{"lx = 24e-6": "lx = 40e-6", "ly = 24e-6": "ly = 40e-6"})
    p = initial_particles(case)
    shape = np.asarray(p.shape)
    np.testing.assert_allclose(shape[:, 0] / shape[:, 1], 2.0, rtol=1e-14)  # the aspect ratio kept
    np.testing.assert_allclose(shape[:, 3:], 4.0)
    d_eq = 2 * np.asarray(volume_equivalent_radius(*shape.T))
    np.testing.assert_allclose(d_eq, particle_sizes_of(case), rtol=1e-12)
    x, q = np.asarray(p.position), np.asarray(p.orientation)
    i, j = np.triu_indices(len(x), 1)
    d = x[j] - x[i]
    d[:, :2] -= np.round(d[:, :2] / 40e-6) * 40e-6
    rot = np.asarray(quaternion_to_matrix(q))
    hit = np.asarray(obb_overlap(d, rot[i], shape[i, :3], rot[j], shape[j, :3], 0.0))
    assert not hit.any()


def test_a_stream_of_sizes_keeps_the_mass_flow_within_half_a_particle():
    from jaxdem.host.initial_state import initial_particles, stream_of
    case = _case('size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.5', count=80,
                 **{"v_vf = 0.5": 'v_vf = 0.5\nkind = "stream"\nmass_flow_rate = 3e-9\nfactory_height = 20e-6'})
    p, stream = initial_particles(case), stream_of(case)
    masses = np.asarray(p.mass)
    np.testing.assert_allclose(stream.slot_masses, masses, rtol=1e-12)
    for k in range(6):
        t = k * stream.interval
        p, _ = stream.insert(p, t, np.random.default_rng([0, 1, k]))
        inserted = masses[np.asarray(p.active)].sum()
        target = case["insertion"]["mass_flow_rate"] * (k + 1) * stream.interval
        last = masses[int(np.asarray(p.active).sum()) - 1]
        assert abs(inserted - target) <= 0.5 * max(last, masses[int(np.asarray(p.active).sum())]) + 1e-30


@pytest.mark.parametrize("extra, says", [
    ('size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.0', "gsd = 1.0 is not allowed"),
    ('size_distribution = "lognormal"\ngsd = 1.5', "d50 = 0.0 is not allowed"),
    ('size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.5\nsize_max = 2e-6', "size_max = 2e-06"),
    ('size_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.5\nradius = 1e-6', "radius = 1e-06 does not apply"),
    ('d50 = 3e-6', "d50 = 3e-06 does not apply to size_distribution = 'mono'"),
    ('size_distribution = "table"', "needs size_table"),
    ('size_distribution = "table"\nsize_classes = [[2e-6, 1e-6, 1.0]]', "need 0 < d_low < d_high"),
    ('shape = "clump"\nedge = 3e-6\nsize_distribution = "lognormal"\nd50 = 3e-6\ngsd = 1.5',
     'not allowed with shape = "clump"'),
])
def test_size_keys_are_checked_by_name(extra, says):
    with pytest.raises(ConfigError, match=None) as e:
        _case(extra)
    assert says in str(e.value), str(e.value)


def test_a_size_table_file_is_read_relative_to_the_case_and_stored_in_it(tmp_path):
    from jaxdem.host.config import stored_case, to_toml
    (tmp_path / "psd.csv").write_text("# laser diffraction, volume %\nd_low,d_high,volume_fraction\n"
                                      "1e-6,2e-6,25\n2e-6,4e-6,75\n")
    text = SMALL_CASE.replace("count = 30", 'count = 40\nsize_distribution = "table"\nsize_table = "psd.csv"')
    (tmp_path / "case.toml").write_text(text)
    case = load_case(str(tmp_path / "case.toml"))
    assert case["particles"]["size_classes"] == ((1e-6, 2e-6, 25.0), (2e-6, 4e-6, 75.0))
    assert "size_table" not in case["particles"]
    assert stored_case(to_toml(case)) == case  # a stored run holds its table, not the path
    (tmp_path / "bad.csv").write_text("d_low,d_high,volume_fraction\n1e-6,2e-6\n")
    with pytest.raises(ConfigError, match="cannot read './bad.csv'"):
        load_case(text.replace("psd.csv", "bad.csv"), is_text=True)  # a case text: relative to the working folder
    (tmp_path / "case2.toml").write_text(text.replace("psd.csv", "bad.csv"))
    with pytest.raises(ConfigError, match=r"bad.csv.*row 2"):
        load_case(str(tmp_path / "case2.toml"))


@pytest.mark.slow  # a run (not the fast tier)
def test_two_sizes_of_ratio_5_list_every_pair_within_its_own_distance_and_no_other():
    """Small spheres (r) thrown at two large ones (5 r) resting on the floor, 300 steps with a rebuild inside
    the chunk: the cell list (cells from the largest pair's distance) holds exactly the pairs within
    r_i + r_j + reach + skin of each other at its reference positions (brute force over every pair)."""
    from helpers import build
    rng = np.random.default_rng(4)
    big = np.array([[10e-6, 10e-6, 3.05e-6], [25e-6, 22e-6, 3.1e-6]])  # r = 3 um, just above the floor
    r_small = 0.6e-6
    u = rng.normal(size=(40, 3))
    u[:, 2] = np.abs(u[:, 2])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    shell = big[np.arange(40) % 2] + (3e-6 + r_small + rng.uniform(0.05e-6, 0.4e-6, (40, 1))) * u
    pos = np.r_[big, shell]
    radius = np.r_[np.full(2, 3e-6), np.full(40, r_small)]
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - radius[:, None] - radius[None] + np.eye(len(pos))
    keep = np.ones(len(pos), bool)
    for k in range(2, len(pos)):  # drop small ones that overlap one kept before them, or the floor
        if (d[k, :k][keep[:k]] < 0.05e-6).any() or pos[k, 2] < r_small:
            keep[k] = False
    pos, radius = pos[keep], radius[keep]
    vel = rng.normal(0, 2.0, pos.shape)
    sim, params, s = build(pos, vel, radius=radius, gravity=(0, 0, -9.81e5), box=(36e-6, 36e-6, 40e-6), dt=1e-9,
                           all_pairs=False, chunk_steps=300)
    s = sim.advance(s, params, 300)
    nb = s.neighbors
    assert int(nb.n_builds) >= 2 and int(s.contacts) > 0  # rebuilt inside the chunk, with contacts
    x = np.asarray(nb.reference_position)
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    dx[:, :2] -= np.round(dx[:, :2] / 36e-6) * 36e-6
    within = np.linalg.norm(dx, axis=1) < radius[i] + radius[j] + sim.reach + sim.skin
    want = set(zip(i[within].tolist(), j[within].tolist()))
    li, lj = np.asarray(nb.i), np.asarray(nb.j)
    got = set(zip(li[li < len(x)].tolist(), lj[li < len(x)].tolist()))
    assert got == want and 0 < len(want) < len(i) // 4
