"""The clump family (shapes/clump.py) against what physics says: a one-sphere clump is a sphere, the
mass properties are the summed spheres', and a cube of spheres landing face down on the floor moves as
its contacts in parallel say."""
import math

import numpy as np
import pytest

from helpers import R, SMALL_CASE, build
from jaxdem.device.contact.damping.tsuji import damping_ratio
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.domain import Domain
from jaxdem.device.engine import make_engine
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material
from jaxdem.device.shapes import pair_geometry
from jaxdem.device.shapes.clump import ClumpGeometry, cube_template, principal_template, template_mass_properties
from jaxdem.device.quaternion import quaternion_to_matrix

BOX = (40e-6, 40e-6, 40e-6)


def clump_engine(template, positions, velocities, material, model="jkr+vdw", dt=2e-9, gravity=(0, 0, 0),
                 orientations=None, angular_velocities=None, chunk_steps=None):
    geometry = pair_geometry("clump", offsets=template[0], radii=template[1])
    dom = Domain(lx=BOX[0], ly=BOX[1], z_bottom=0.0, z_top=BOX[2])
    ps = geometry.particles(np.asarray(positions, float), material.density, velocity=np.asarray(velocities, float),
                            orientation=orientations)
    if angular_velocities is not None:
        from jaxdem.device._pytree import replace
        ps = replace(ps, angular_velocity=np.asarray(angular_velocities, float))
    eng = make_engine(dom, ForceModel(model), max_radius=geometry.bounding_radius(), d_max=material.d_max,
                      skin=0.3 * geometry.bounding_radius(), geometry=geometry, all_pairs=len(positions) <= 4)
    params = make_params(material, dt=dt, gravity=gravity)
    return eng, params, eng.initial_state(ps, params, chunk_steps=chunk_steps)


def test_a_clump_of_one_sphere_moves_as_the_sphere():
    """Three adhesive spheres, spinning, colliding in flight and landing on the floor: the same run as
    one-sphere clumps (their rigid-body rotation with an isotropic inertia is the spheres' rotation)."""
    mat = Material(surface_energy=0.004)
    pos = [[20e-6, 20e-6, R + 0.2e-6], [20e-6 + 2 * R + 0.05e-6, 20e-6, R + 1.0e-6], [20e-6, 20e-6 + 2.1 * R, 3 * R]]
    vel = [[0.05, 0.0, -0.1], [-0.1, 0.02, -0.2], [0.0, -0.05, -0.3]]
    w = [[0.0, 2e4, 0.0], [1e4, 0.0, -3e4], [0.0, 0.0, 5e4]]
    sph, params, s = build(pos, vel, model="jkr+vdw", material=mat, gravity=(0, 0, -9.81))
    from jaxdem.device._pytree import replace
    s = sph.refresh_forces(replace(s, particles=replace(s.particles, angular_velocity=np.asarray(w))), params)
    clu, cparams, c = clump_engine((((0.0, 0.0, 0.0),), (R,)), pos, vel, mat, gravity=(0, 0, -9.81),
                                   angular_velocities=w, chunk_steps=1500)
    s, c = sph.advance(s, params, 1500), clu.advance(c, cparams, 1500)
    assert int(s.contacts) >= 1 and int(s.wall_contacts) >= 1  # pair and floor contacts were made
    assert (int(c.contacts), int(c.wall_contacts)) == (int(s.contacts), int(s.wall_contacts))
    for field, scale in (("position", R), ("velocity", 0.1), ("angular_velocity", 1e4)):
        a, b = np.asarray(getattr(s.particles, field)), np.asarray(getattr(c.particles, field))
        assert np.abs(a - b).max() <= 1e-9 * scale, (field, np.abs(a - b).max())
    assert np.allclose(np.asarray(c.particles.inertia), np.asarray(s.particles.inertia), rtol=1e-14, atol=0)


def _quadrature_inertia(offsets, radii, n=48):
    """Volume, centre and inertia tensor per unit density of the summed spheres by a midpoint grid on
    each sphere's cube (independent of the closed form)."""
    vol, first, second = 0.0, np.zeros(3), np.zeros((3, 3))
    for o, r in zip(np.asarray(offsets), np.asarray(radii)):
        t = (np.arange(n) + 0.5) / n * 2 * r - r
        g = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
        g = g[np.sum(g * g, axis=1) <= r * r] + o
        dv = (2 * r / n) ** 3
        vol += len(g) * dv
        first += g.sum(0) * dv
        second += g.T @ g * dv
    centre = first / vol
    cov = second - vol * np.outer(centre, centre)  # sum x x^T dV about the centre
    return vol, centre, np.trace(cov) * np.eye(3) - cov


def test_mass_properties_are_the_summed_spheres_about_the_principal_axes():
    offsets = [[0.0, 0.0, 0.0], [1.3e-6, 0.2e-6, 0.0], [0.1e-6, 0.0, 0.9e-6]]
    radii = [0.8e-6, 0.5e-6, 0.6e-6]
    vol, centre, inertia = _quadrature_inertia(offsets, radii)
    v, c, i = template_mass_properties(offsets, radii)
    assert v == pytest.approx(sum(4 / 3 * math.pi * r**3 for r in radii), rel=1e-12)
    assert v == pytest.approx(vol, rel=3e-3) and np.allclose(c, centre, atol=3e-3 * 1e-6)
    assert np.allclose(i, inertia, rtol=0, atol=1e-2 * np.abs(inertia).max())
    geometry = ClumpGeometry(*principal_template(offsets, radii))  # refused unless centred and principal
    rho = 2730.0
    moments = geometry.principal_inertia(rho)
    assert np.allclose(np.sort(moments), rho * np.linalg.eigvalsh(inertia), rtol=1e-2)
    assert np.allclose(np.sort(moments), rho * np.linalg.eigvalsh(i), rtol=1e-12)
    p = geometry.particles([[10e-6, 10e-6, 10e-6]], rho)
    assert float(p.mass[0]) == pytest.approx(rho * v, rel=1e-14)
    assert float(p.radius[0]) ** 3 == pytest.approx(3 * v / (4 * math.pi), rel=1e-12)  # volume-equivalent
    far = np.max(np.linalg.norm(np.asarray(geometry.offsets), axis=1) + np.asarray(geometry.radii))
    assert float(p.bounding_radius[0]) == pytest.approx(far, rel=1e-14)
    with pytest.raises(ValueError, match="principal_template"):
        ClumpGeometry(tuple(map(tuple, offsets)), tuple(radii))  # not about its centre of mass


def _face_down_cube(material, speed, dt=1e-9):
    """A 2 x 2 x 2 clump cube (edge 3 um) falling face down onto the floor at ``speed``: its z velocity
    and spin after the bounce, the number of floor contacts at the deepest point."""
    template = cube_template(3e-6, 2)
    r = template[1][0]
    z = 0.5 * 3e-6 + 2e-9
    eng, params, s = clump_engine(template, [[20e-6, 20e-6, z]], [[0.0, 0.0, -speed]], material, model="hertz",
                                  dt=dt, chunk_steps=100)  # _bounce's chunk
    s, most = _bounce(eng, params, s)
    return float(s.particles.velocity[0, 2]), np.abs(np.asarray(s.particles.angular_velocity)).max(), most, r


def _bounce(eng, params, s):
    """The state once the body has left the floor moving up (chunks of 100 steps) and the most floor
    contacts it had on the way."""
    most = 0
    for _ in range(40):
        s = eng.advance(s, params, 100)
        most = max(most, int(s.wall_contacts))
        if int(s.wall_contacts) == 0 and float(s.particles.velocity[0, 2]) > 0:
            break
    return s, most


def test_an_elastic_clump_cube_rebounds_face_down_at_its_impact_speed():
    v, spin, contacts, _ = _face_down_cube(Material(restitution=1.0, friction=0.5), 0.2)
    assert contacts == 4  # the four spheres of its lower face
    assert v == pytest.approx(0.2, rel=1e-4) and spin < 1e-3


def test_a_damped_clump_cube_rebounds_as_its_four_contacts_in_parallel():
    """Each of the four contacts carries a quarter of the mass but is damped with the whole body's m*
    (Tsuji: eta ~ sqrt(S m*)): the bounce is that of one sphere of the clump's sphere radius and a quarter
    of its mass whose restitution e' has the damping ratio beta(e') = 2 beta(e)."""
    e = 0.7
    v, spin, contacts, r = _face_down_cube(Material(restitution=e), 0.2)
    beta2 = 2.0 * float(damping_ratio(e))
    e_parallel = math.exp(math.pi * beta2 / math.sqrt(1.0 - beta2**2))  # ln e' / sqrt(ln^2 e' + pi^2) = beta2
    quarter = Material(restitution=e_parallel, density=2730.0 * 2.0)  # 2 spheres' mass in one: M / 4
    sph, params, s = build([[20e-6, 20e-6, r + 2e-9]], [[0.0, 0.0, -0.2]], model="hertz", material=quarter,
                           dt=1e-9, radius=r)
    s, _ = _bounce(sph, params, s)
    v_sphere = float(s.particles.velocity[0, 2])
    assert contacts == 4 and spin < 1e-3
    assert v < 0.2 * e  # more dissipative than one contact of restitution e
    assert v == pytest.approx(v_sphere, rel=1e-6)


CLUMP_CASE = SMALL_CASE.replace("[particles]\n", '[particles]\nshape = "clump"\nedge = 3.0e-6\nspheres_per_edge = 2\n')


def test_a_case_of_clump_cubes_is_validated_placed_by_true_shape_and_given_its_spheres_time_step():
    from jaxdem.host.case_engine import build, geometry_of
    from jaxdem.host.config import ConfigError, load_case
    from jaxdem.host.initial_state import initial_state_of, params_of
    from jaxdem.device.materials import rayleigh_time
    case = load_case(CLUMP_CASE, is_text=True)
    family = geometry_of(case)
    assert family.spheres == 8 and family.radii[0] == pytest.approx(0.75e-6, rel=1e-14)
    m = case["material"]
    t_r = rayleigh_time(0.75e-6, m["density"], m["youngs_modulus"], m["poisson_ratio"])
    assert case.resolved.dt == pytest.approx(case["run"]["dt_fraction"] * t_r, rel=1e-12)  # the spheres', not r_eq's
    assert case.resolved.bounding_radius == pytest.approx(math.sqrt(3) * 0.75e-6 + 0.75e-6, rel=1e-12)
    eng = build(case)
    params = params_of(case)
    s = initial_state_of(case, eng, params)
    assert s.tangential.shape[1] == 3 * 64 and s.wall_tangential.shape[2] == 3 * 8
    x = np.asarray(s.particles.position)
    q = np.asarray(s.particles.orientation)
    assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 1e-12 and np.abs(q[:, 0]).min() < 0.999  # turned at random
    # no two spheres of different clumps overlap at t = 0 (placement by the cubes' boxes, which hold them)
    centres = (x[:, None, :] + np.einsum("nij,kj->nki", np.asarray(quaternion_to_matrix(q)),
                                         np.asarray(family.offsets))).reshape(-1, 3)
    owner = np.repeat(np.arange(len(x)), 8)
    d = centres[:, None, :] - centres[None, :, :]
    d[..., :2] -= np.round(d[..., :2] / np.array([24e-6, 24e-6])) * np.array([24e-6, 24e-6])
    dist = np.linalg.norm(d, axis=-1)[owner[:, None] != owner[None, :]]
    assert dist.min() >= 2 * 0.75e-6
    with pytest.raises(ConfigError, match=r"\[particles\] edge = 3e-06 does not apply to shape = 'sphere'.*"
                                          "edge is a clump key"):
        load_case(CLUMP_CASE.replace('shape = "clump"\n', ""), is_text=True)
    with pytest.raises(ConfigError, match=r"spheres_per_edge = 9 is not allowed"):
        load_case(CLUMP_CASE.replace("spheres_per_edge = 2", "spheres_per_edge = 9"), is_text=True)
