"""Species: blends of materials, shapes and sizes in one case ([[species]]). Their counts against the stated
fractions, each particle's shape, size and material, the mixing rules of unlike materials against their
closed forms, the errors, the stored case and overrides, and a blend's bed species by species."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from helpers import SMALL_CASE
from jaxdem.host.config import ConfigError, load_case

BLEND = """
[[species]]
name = "coarse"
mass_fraction = 0.7
radius = 2e-6
[species.material]
density = 1500.0
surface_energy = 0.001
[[species]]
name = "fine"
mass_fraction = 0.3
radius = 1e-6
"""


def _case(species=BLEND, count=60, particles="", **swap):
    text = SMALL_CASE.replace("count = 30", f"count = {count}\n{particles}") + species
    for a, b in swap.items():
        text = text.replace(a, b)
    return load_case(text, is_text=True)


def test_species_counts_follow_their_mass_fractions_and_the_slots_are_shuffled():
    from jaxdem.host.config import species_views
    from jaxdem.host.initial_state import initial_particles, particle_species_of
    case = _case(count=200)
    x = [v.number_fraction for v in species_views(case)]
    # mass fractions to number fractions: x_s proportional to w_s / m_s
    m = [1500.0 * 4 / 3 * math.pi * 2e-6**3, 2730.0 * 4 / 3 * math.pi * 1e-6**3]
    want = np.array([0.7 / m[0], 0.3 / m[1]])
    np.testing.assert_allclose(x, want / want.sum(), rtol=1e-12)
    p = initial_particles(case)
    sid, mass = np.asarray(p.material_id), np.asarray(p.mass)
    assert (np.bincount(sid) == np.round(np.array(x) * 200)).all()
    assert abs(mass[sid == 0].sum() / mass.sum() - 0.7) < m[0] / mass.sum()  # within one coarse particle
    np.testing.assert_allclose(np.asarray(p.radius), np.where(sid == 0, 2e-6, 1e-6))
    np.testing.assert_allclose(mass, np.where(sid == 0, 1500.0, 2730.0) * 4 / 3 * math.pi * np.asarray(p.radius) ** 3,
                               rtol=1e-12)
    assert 0 < np.mean(sid[:100] == 0) < 1  # the blend is mixed slot by slot (a stream inserts both at once)
    np.testing.assert_array_equal(sid, particle_species_of(case))  # the same seed, the same blend
    by_number = _case(BLEND.replace("mass_fraction = 0.7", "number_fraction = 0.25")
                      .replace("mass_fraction = 0.3", "number_fraction = 0.75"), count=200)
    assert (np.bincount(particle_species_of(by_number)) == [50, 150]).all()


def test_superquadric_species_have_their_own_shape_size_distribution_and_material():
    """Cubes, spheres (n1 = n2 = 2) and lognormal rods in one superquadric case, placed without overlap."""
    from jaxdem.device.quaternion import quaternion_to_matrix
    from jaxdem.device.shapes.superquadric import obb_overlap, superquadric_volume, volume_equivalent_radius
    from jaxdem.host.case_engine import geometry_of, isotropic_of, shape_exponent_of
    from jaxdem.host.initial_state import initial_particles, params_of, particle_sizes_of
    species = """
[[species]]
name = "cubes"
number_fraction = 0.5
a = 1.5e-6
b = 1.5e-6
c = 1.5e-6
n1 = 8
n2 = 8
[[species]]
name = "spheres"
number_fraction = 0.25
a = 1.2e-6
b = 1.2e-6
c = 1.2e-6
n1 = 2
n2 = 2
[species.material]
density = 1000.0
friction = 0.2
[[species]]
name = "rods"
number_fraction = 0.25
a = 3e-6
b = 1e-6
c = 1e-6
n1 = 4
n2 = 4
size_distribution = "lognormal"
d50 = 2.5e-6
gsd = 1.3
"""
    case = _case(species, count=48, particles='shape = "superquadric"',
                 **{"lx = 24e-6": "lx = 40e-6", "ly = 24e-6": "ly = 40e-6"})
    assert shape_exponent_of(case) is None  # unlike blockiness: the general path
    assert not isotropic_of(case)  # the rods' inertia is not: the rigid-body rotation
    p = initial_particles(case)
    sid, shape = np.asarray(p.material_id), np.asarray(p.shape)
    assert (np.bincount(sid) == [24, 12, 12]).all()
    np.testing.assert_allclose(shape[sid == 0], np.tile([1.5e-6, 1.5e-6, 1.5e-6, 8, 8], (24, 1)))
    np.testing.assert_allclose(shape[sid == 1], np.tile([1.2e-6, 1.2e-6, 1.2e-6, 2, 2], (12, 1)))
    kind = np.asarray(p.shape_id)  # the sphere species is made of spheres (the family's sphere pairs), the rest not
    assert (kind[sid == 1] == 0).all() and (kind[sid != 1] == 1).all()
    two = _case(species.split("[[species]]\nname = \"rods\"")[0].replace("number_fraction = 0.25", "number_fraction = 0.5"),
                count=48, particles='shape = "superquadric"', **{"lx = 24e-6": "lx = 40e-6", "ly = 24e-6": "ly = 40e-6"})
    assert shape_exponent_of(two) == 8  # cubes and spheres: the cubes' integer-power path, each body its own n
    assert geometry_of(two).spheres and not geometry_of(case).spheres
    assert isotropic_of(two)  # and both isotropic: the exact rotation of omega dt
    rods = shape[sid == 2]
    np.testing.assert_allclose(rods[:, 0] / rods[:, 1], 3.0, rtol=1e-14)  # scaled at their aspect ratio
    assert rods[:, 0].std() > 0  # drawn sizes
    np.testing.assert_allclose(2 * np.asarray(volume_equivalent_radius(*shape.T)), particle_sizes_of(case), rtol=1e-12)
    rho = np.where(sid == 1, 1000.0, 2730.0)
    np.testing.assert_allclose(np.asarray(p.mass), rho * np.asarray(superquadric_volume(*shape.T)), rtol=1e-12)
    params = params_of(case)
    np.testing.assert_allclose(params.material.friction, [0.5, 0.2, 0.5])
    np.testing.assert_allclose(params.material.density, [2730.0, 1000.0, 2730.0])
    assert float(params.wall.friction) == 0.5  # the walls: [material]
    x, q = np.asarray(p.position), np.asarray(p.orientation)
    i, j = np.triu_indices(len(x), 1)
    d = x[j] - x[i]
    d[:, :2] -= np.round(d[:, :2] / 40e-6) * 40e-6
    rot = np.asarray(quaternion_to_matrix(q))
    rb = np.asarray(p.bounding_radius)
    touching = np.linalg.norm(d, axis=1) < rb[i] + rb[j]  # true shapes overlap only where both their bounding
    boxes = np.asarray(obb_overlap(d, rot[i], shape[i, :3], rot[j], shape[j, :3], 0.0))  # spheres and boxes do
    assert not (touching & boxes).any() and touching.any()
    # the time step: the shortest Rayleigh time of the species (the smallest rod)
    from jaxdem.device.materials import rayleigh_time
    m = case["material"]
    assert case.resolved.dt == pytest.approx(0.2 * rayleigh_time(case.resolved.size_range[0] / 2, m["density"],
                                                                 m["youngs_modulus"], m["poisson_ratio"]), rel=1e-12)


def test_unlike_materials_mix_by_the_stated_rules():
    """The force between a particle of material A and one of B equals the force of one material whose
    values give the mixed pair: E, G by the harmonic mean (same nu), gamma the geometric mean, e and mu_s the
    arithmetic mean (docs/physics.md). Both spheres overlap by 20 nm, slide and approach."""
    from jaxdem.device.contact.force_model import ForceModel
    from jaxdem.device.domain import Domain
    from jaxdem.device.forces import compute_forces, make_params
    from jaxdem.device.materials import Material
    from jaxdem.device.shapes import pair_geometry
    from jaxdem.device.shapes.sphere import make_spheres
    r = 1.5e-6
    pos = np.array([[10e-6, 10e-6, 10e-6], [10e-6 + 2 * r - 2e-8, 10e-6, 10e-6]])
    vel = np.array([[0.05, 0.02, 0.0], [-0.05, 0.0, 0.01]])
    a = Material(youngs_modulus=5e6, surface_energy=0.004, restitution=0.2, friction=0.6)
    b = Material(youngs_modulus=2e7, surface_energy=0.001, restitution=0.6, friction=0.2)
    mixed = Material(youngs_modulus=2 / (1 / 5e6 + 1 / 2e7), surface_energy=math.sqrt(0.004 * 0.001),
                     restitution=0.4, friction=0.4)
    dom = Domain(lx=20e-6, ly=20e-6, z_bottom=0.0, z_top=20e-6)
    geometry, model = pair_geometry("sphere"), ForceModel("jkr+vdw")
    i, j = jnp.array([0]), jnp.array([1])

    def force(table, ids, history):
        p = make_spheres(pos, r, 2730.0, velocity=vel, material_id=ids)
        out = compute_forces(dom, model, geometry, p, i, j, history, jnp.zeros((2, len(dom.wall_list), 3)),
                             make_params(table, dt=1e-9), 1e-9)
        return np.asarray(out.force), np.asarray(out.tangential)

    spring = jnp.array([[0.0, 1e-9, 0.0]])  # a loaded tangential spring: friction and G* matter
    f_ab, t_ab = force([a, b], [0, 1], spring)
    f_mix, t_mix = force([mixed], [0, 0], spring)
    np.testing.assert_allclose(f_ab, f_mix, rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(t_ab, t_mix, rtol=1e-12, atol=1e-24)
    f_aa, _ = force([a, b], [0, 0], spring)
    f_a, _ = force([a], [0, 0], spring)
    np.testing.assert_allclose(f_aa, f_a, rtol=1e-14, atol=1e-24)  # like particles: their own material
    assert np.abs(f_ab - f_aa).max() > 1e-3 * np.abs(f_aa).max()  # and the mixed pair differs from it


@pytest.mark.parametrize("species, particles, says", [
    (BLEND, "radius = 2e-6", "[particles] radius = 2e-06 does not apply with [[species]]"),
    (BLEND.replace("mass_fraction = 0.3", "fraction = 0.3"), "", "unknown key [[species]] #2 ('fine') fraction"),
    (BLEND.replace("mass_fraction = 0.3\n", ""), "", "give one of mass_fraction or number_fraction"),
    (BLEND.replace("mass_fraction = 0.3", "number_fraction = 0.3"), "", "give the same fraction in every"),
    (BLEND.replace("mass_fraction = 0.3", "mass_fraction = 0.2"), "", "the fractions sum to 0.9"),
    (BLEND.replace('name = "fine"', 'name = "coarse"'), "", "name = 'coarse' is not allowed: another species"),
    (BLEND.replace("density = 1500.0", "density = -1.0"), "", "[[species]] #1 ('coarse') material density = -1.0"),
    (BLEND.replace("radius = 1e-6", "a = 1e-6"), "", "a = 1e-06 does not apply to shape = 'sphere'"),
    (BLEND, 'shape = "clump"', '[[species]] is not allowed with [particles] shape = "clump"'),
    (BLEND + "[[species]]\nname = 'x'\nmass_fraction = 0.1\nsize_distribution = 'lognormal'\ngsd = 1.5\n", "",
     "[[species]] #3 ('x') d50 = 0.0 is not allowed"),
])
def test_species_keys_are_checked_by_name(species, particles, says):
    with pytest.raises(ConfigError) as e:
        _case(species, particles=particles)
    assert says in str(e.value), str(e.value)


def test_a_species_case_is_stored_whole_and_its_keys_set_by_name():
    from jaxdem.host.config import check_resume, replace, species_views, stored_case, to_toml
    case = _case()
    assert stored_case(to_toml(case)) == case
    set_by_name = load_case(SMALL_CASE.replace("count = 30", "count = 60") + BLEND, is_text=True,
                            overrides=["species.fine.material.surface_energy=0.002", "species.coarse.radius=2.5e-6"])
    views = species_views(set_by_name)
    assert [v["material"]["surface_energy"] for v in views] == [0.001, 0.002]
    assert views[0]["particles"]["radius"] == 2.5e-6
    # [material] is every species' default: a species that does not give a value follows it
    wet = replace(case, {"material.surface_energy": 0.008})
    assert [v["material"]["surface_energy"] for v in species_views(wet)] == [0.001, 0.008]
    with pytest.raises(ConfigError, match=r"NAME one of \['coarse', 'fine'\]"):
        replace(case, {"species.medium.radius": 1e-6})
    with pytest.raises(ConfigError, match=r"\[\[species\]\] tables differ"):
        check_resume(case, set_by_name, "run.h5")


def test_a_blends_bed_is_reported_species_by_species():
    """A bed of two layers, coarse spheres resting on fine ones: each species' profile is where its layer is,
    its share of the solid volume its spheres', and the touching pairs count within and between layers."""
    from jaxdem.analysis.run_analysis import COORDINATION_TOLERANCE, snapshot_bed
    from jaxdem.analysis.species import species_bed
    case = _case(count=60)
    L = case["domain"]["lx"]  # 24 um: 12 x 12 fine spheres (r = 1 um) touching in a square lattice, 6 x 6 coarse
    fine = [[x, y, 1e-6] for x in np.arange(1e-6, L, 2e-6) for y in np.arange(1e-6, L, 2e-6)]
    z_coarse = 1e-6 + math.sqrt(3e-6**2 - 2e-12) - 1e-12  # (r = 2 um) on the 4 fine ones under each, 1 um off in x, y
    coarse = [[x, y, z_coarse] for x in np.arange(2e-6, L, 4e-6) for y in np.arange(2e-6, L, 4e-6)]
    x = np.array(fine + coarse)
    r = np.r_[np.full(len(fine), 1e-6), np.full(len(coarse), 2e-6)]
    sid = np.r_[np.ones(len(fine), np.int32), np.zeros(len(coarse), np.int32)]
    snap = {"position": x, "radius": r, "bounding_radius": r, "active": np.ones(len(x), bool),
            "orientation": np.tile([1.0, 0, 0, 0], (len(x), 1)), "species": sid, "time": 0.0}
    bed = snapshot_bed(snap, case)
    out = species_bed(case, snap, bed, COORDINATION_TOLERANCE)
    assert bed["mask"].all() and set(out) == {"coarse", "fine"}
    v = 4 / 3 * math.pi * r**3
    assert out["fine"]["bed_volume_share"] == pytest.approx(v[sid == 1].sum() / v.sum(), rel=1e-6)
    assert out["fine"]["bed_particles"] == 144 and out["coarse"]["particles"] == 36
    z = np.asarray(bed["z"])
    fine_phi, coarse_phi = np.asarray(out["fine"]["profile_phi"]), np.asarray(out["coarse"]["profile_phi"])
    assert (z[fine_phi > 0] - 2 * case.resolved.half_size < 2e-6).all()
    assert (z[coarse_phi > 0] + 2 * case.resolved.half_size > z_coarse - 2e-6).all()
    # each lattice: 2 pairs a sphere (4 neighbours, periodic); between: 4 fine under each coarse sphere
    assert out["fine"]["bed_contacts_with"] == {"coarse": 144, "fine": 288}
    assert out["coarse"]["bed_contacts_with"] == {"coarse": 72, "fine": 144}
    assert out["fine"]["bed_mean_coordination"] == pytest.approx(5.0)  # 4 fine and the coarse one above
    assert out["coarse"]["bed_mean_coordination"] == pytest.approx(8.0)  # 4 coarse and 4 fine


@pytest.mark.slow  # a run (not the fast tier)
def test_a_blend_runs_and_writes_each_particles_species(tmp_path):
    """A poured blend: run.h5 and run.xdmf hold each particle's species, analysis.json the bed by species."""
    import json

    import h5py

    from jaxdem.host.runner import run_case
    case = _case(count=40, **{"duration = 2.0e-5": "duration = 1.0e-5"})
    run_case(case, str(tmp_path), make_figures=False)
    with h5py.File(tmp_path / "run.h5") as f:
        last = f["snapshots"][sorted(f["snapshots"])[-1]]
        sid, r = last["species"][()], last["radius"][()]
    np.testing.assert_allclose(r, np.where(sid == 0, 2e-6, 1e-6))
    from jaxdem.host.io import write_xdmf
    assert 'Attribute Name="species"' in open(write_xdmf(str(tmp_path))).read()
    analysis = json.loads((tmp_path / "analysis.json").read_text())
    by = analysis["species"]
    assert by["coarse"]["particles"] + by["fine"]["particles"] == 40
    assert by["coarse"]["particles"] == int(np.sum(sid == 0))


def test_a_sphere_against_a_cube_is_solved_as_a_sphere_on_both_paths():
    """A sphere among the paper's cubes: its pairs with cubes solved with its own n = 2, on the general path and
    on the integer-power path built with spheres=True (built without, that path takes n = 8 for both bodies: a
    sphere would be a cube of its radius, up to 0.4 r off, and such an engine refuses the blend by name)."""
    from jaxdem.device.shapes import pair_geometry
    from jaxdem.device.shapes.sphere import make_spheres
    from jaxdem.device.quaternion import quaternion_to_matrix
    from jaxdem.device.shapes.superquadric import bounding_radius, make_superquadrics, superquadric_pair
    a, r, n_pairs = 1.5e-6, 1.8e-6, 40
    rng = np.random.default_rng(5)
    # the cube's surface, densely: a 6 x 301 x 301 grid on the faces of [-1, 1]^3 projected along its rays
    # (h has degree one: v / h(v) lies on the surface), spacing about 0.01 um
    t = np.linspace(-1.0, 1.0, 301)
    s1, s2 = (g.ravel() for g in np.meshgrid(t, t))
    ones = np.ones_like(s1)
    v = np.concatenate([np.stack(np.roll([sign * ones, s1, s2], k, axis=0), -1) for k in range(3) for sign in (-1, 1)])
    surface = a * v / (np.sum(v**8, axis=1) ** 0.125)[:, None]
    # the sphere's centre along a random body-frame direction u, where the ray leaves the cube (1 / h(u) a) plus
    # r less up to 0.05 r: a shallow contact (at least that deep)
    u = rng.normal(size=(n_pairs, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    centre = u * (a / np.sum(u**8, axis=1) ** 0.125 + r * (1.0 - rng.uniform(0.0, 0.05, n_pairs)))[:, None]
    reference = np.array([r - np.sqrt(np.min(np.sum((surface - c) ** 2, axis=1))) for c in centre])
    q = rng.normal(size=(n_pairs, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    d = np.einsum("pij,pj->pi", np.asarray(quaternion_to_matrix(jnp.asarray(q))), centre)  # to the lab frame
    b = float(bounding_radius(a, a, a, 8.0, 8.0))
    assert np.all(reference > 0)
    for exponent, spheres in ((None, False), (8, True)):  # the general path; the integer-power one, each body its n
        g, _, ok, _ = superquadric_pair(
            jnp.asarray(d), jnp.asarray(q), jnp.tile(jnp.array([a, a, a, 8.0, 8.0]), (n_pairs, 1)),
            jnp.full(n_pairs, b),
            jnp.tile(jnp.array([1.0, 0, 0, 0]), (n_pairs, 1)), jnp.tile(jnp.array([r, r, r, 2.0, 2.0]), (n_pairs, 1)),
            jnp.full(n_pairs, r), 0.0, jnp.zeros((n_pairs, 8)), exponent=exponent, spheres=spheres)
        assert np.all(np.asarray(ok)), exponent
        # the midway point's overlap is the sphere's depth to second order: measured within 0.9 % (0.14 r deep);
        # solved as a cube of radius r (n = 8 for both bodies) some pairs go unconverged, others are 40 % off
        np.testing.assert_allclose(np.asarray(g.overlap), reference, rtol=0.02, err_msg=str(exponent))
    cube = make_superquadrics(np.zeros((1, 3)), [a, a, a, 8.0, 8.0], 2730.0)
    sphere = make_spheres(np.ones((1, 3)), r, 2730.0)
    shape_id = np.concatenate([cube.shape_id, sphere.shape_id])
    shape = np.concatenate([cube.shape, sphere.shape])
    why = pair_geometry("superquadric", shape_exponent=8).unsupported(shape_id, shape)
    assert "shape_exponent=8" in why and "spheres=True" in why
    assert pair_geometry("superquadric").unsupported(shape_id, shape) is None
    assert pair_geometry("superquadric", shape_exponent=8, spheres=True).unsupported(shape_id, shape) is None
    assert pair_geometry("superquadric", shape_exponent=8).unsupported(cube.shape_id, cube.shape) is None
