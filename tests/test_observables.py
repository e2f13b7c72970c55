"""Calibration observables (calibration/observables.py): physics of each against closed forms, their
derivatives against central finite differences, their errors, and the fit through the new ones."""
import json
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from calibration.fit import Parameter, fit
from calibration.observables import ObservableError, pair_impact, pressed_pair
from jaxdem.device.contact.damping.tsuji import damping_coefficient, normal_stiffness
from jaxdem.device.contact.normal.jkr import normal_force_jkr
from jaxdem.device.contact.nonbonded.vdw import force_vdw
from jaxdem.device.materials import Material, effective_youngs_modulus, rayleigh_time, sphere_mass
from jaxdem.device.compiler import jit

R = 1.82e-6


def _closed_form(m, overlaps, rate, model):
    """Elastic-adhesive force (minus vdW) and damping force eta_n(delta) * rate of a sphere pair [N]."""
    E = effective_youngs_modulus(m.youngs_modulus, m.poisson_ratio, m.youngs_modulus, m.poisson_ratio)
    d = jnp.asarray(overlaps)
    f = normal_force_jkr(d, R / 2, E, m.surface_energy)
    if model == "jkr+vdw":
        f = f - force_vdw(d, R / 2, m.surface_energy, m.d_min, m.d_max)
    m_eff = 0.5 * float(sphere_mass(R, m.density))
    eta = damping_coefficient(m.restitution, normal_stiffness(jnp.sqrt(R / 2 * jnp.maximum(d, 0.0)), E), m_eff)
    return np.array(f), np.array(jnp.where(d > 0, eta * rate, 0.0))


@pytest.mark.parametrize("model", ["jkr", "jkr+vdw"])
def test_pressed_pair_is_the_contact_law_plus_its_damping(model):
    """Loading and unloading at the same overlap differ only by the damping force, of opposite sign:
    their mean is the elastic-adhesive law in closed form, their half difference eta_n(delta) * rate."""
    m = Material(surface_energy=0.0004)
    ov = np.array([-5e-9, 2e-9, 5e-9, 1e-8, 1.5e-8])
    for rate in (0.01, 0.1):
        obs = pressed_pair(m, ov, model=model, radius=R, rate=rate)
        f = np.asarray(jit(obs)({}))
        k = len(ov)
        read = obs.path_overlaps[:k]
        assert np.allclose(obs.path_overlaps[k:], read, rtol=0, atol=1e-20)
        elastic, damping = _closed_form(m, read, rate, model)
        damping[read == read.max()] = 0.0  # the turning point: at rest
        mean, half = 0.5 * (f[:k] + f[k:]), 0.5 * (f[:k] - f[k:])
        assert np.allclose(mean, elastic, rtol=1e-9, atol=1e-9 * np.max(np.abs(elastic)))
        assert np.allclose(half, damping, rtol=1e-9, atol=1e-12 * np.max(np.abs(elastic)))
        assert np.all(half[(read > 0) & (read < read.max())] > 0)  # loading pushes harder than unloading
    # the gap reading: no contact force; with vdW only the van der Waals attraction
    assert (f[0] == 0.0) if model == "jkr" else (f[0] < 0 and f[k] == pytest.approx(f[0], rel=1e-12))


def test_pressed_pair_gradients_match_central_differences():
    m = Material(surface_energy=0.0004)
    obs = pressed_pair(m, [2e-9, 1e-8], model="jkr+vdw", radius=R, rate=0.05)
    x0 = {"surface_energy": 0.0004, "youngs_modulus": 5e6, "restitution": 0.3}
    J = jit(jax.jacrev(lambda x: obs(x) / obs.scale))(x0)
    f = jit(lambda x: obs(x) / obs.scale)
    for k, v in x0.items():
        h = 1e-4 * v
        fd = (np.asarray(f({**x0, k: v + h})) - np.asarray(f({**x0, k: v - h}))) / (2 * h)
        assert np.allclose(np.asarray(J[k]), fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd))), k


def test_pressed_pair_fit_recovers_surface_energy_and_modulus():
    m = Material()
    obs = pressed_pair(m, [2e-9, 5e-9, 1e-8, 2e-8], model="jkr", radius=R)
    target = np.asarray(jit(obs)({"surface_energy": 0.0004, "youngs_modulus": 5e6}))
    res = fit(obs, target, [Parameter("surface_energy", 0.002), Parameter("youngs_modulus", 1e7)])
    assert res.fitted["surface_energy"] == pytest.approx(0.0004, rel=1e-3)
    assert res.fitted["youngs_modulus"] == pytest.approx(5e6, rel=1e-3)


def test_phases_average_impacts_over_the_gap_across_one_step():
    """phases = M runs each speed M times with the gap shifted across one step: the mean of those runs,
    each the phases = 1 impact at its gap; and the time-step stair shrinks."""
    m = Material(surface_energy=0.0004)
    o2 = pair_impact(m, [1.0], model="jkr", radius=R, steps=400, phases=2)  # parted by then: 800 steps' values
    one = pair_impact(m, [1.0], model="jkr", radius=R, steps=400)
    dt = 0.2 * rayleigh_time(R, m.density, m.youngs_modulus, m.poisson_ratio)
    shifted = pair_impact(m, [1.0], model="jkr", radius=R, steps=400, gap=2e-8 + 0.5 * 1.0 * dt)
    e2, e1, es = (float(o({})[0]) for o in (o2, one, shifted))
    assert e2 == pytest.approx(0.5 * (e1 + es), rel=1e-12)
    assert e1 != es  # the phase matters at this step


def test_sphere_impact_reverse_gradients_match_central_differences():
    """The pair-impact observable (phase-averaged) differentiated in reverse mode, against central differences
    of small steps inside one stair (the pathwise derivative is the local one: physics.md)."""
    m = Material(surface_energy=0.0004)
    obs = pair_impact(m, [2.0], model="jkr+vdw", radius=R, steps=400, phases=2)  # parted: 800 steps' to 1e-13
    assert obs.differentiation == "reverse"
    x0 = {"surface_energy": 0.0004, "restitution": 0.3, "youngs_modulus": 5e6}
    value_and_grad = jit(jax.value_and_grad(lambda x: obs(x)[0]))  # one program: the values and the gradient
    _, J = value_and_grad(x0)
    for k, v in x0.items():
        h = 1e-6 * v
        fd = (float(value_and_grad({**x0, k: v + h})[0]) - float(value_and_grad({**x0, k: v - h})[0])) / (2 * h)
        assert np.allclose(float(J[k]), fd, rtol=1e-4, atol=1e-6 * abs(fd) / v), k


@pytest.mark.slow
def test_phase_averaging_shrinks_the_time_step_stair():
    """At 0.2 Rayleigh times and 3 m/s JKR restitution jumps by ~0.012 between e_mat 0.302 and 0.303
    (JKR's -(8/9) F_c switching at delta = 0 one step earlier); averaged over 8 phases no rise on that
    grid exceeds a fifth of it (measured: 0.0117 -> 0.0019 on a grid of 0.0005)."""
    m = Material(surface_energy=0.0004)
    grid = np.arange(0.2975, 0.3075, 0.0005)
    rises = []
    for M in (1, 8):
        obs = pair_impact(m, [3.0], model="jkr", radius=R, steps=400, phases=M)  # parted: 3 000 steps' to 1e-13
        f = jit(lambda e: obs({"restitution": e})[0])
        rises.append(np.max(np.diff([float(f(e)) for e in grid])))
    assert rises[0] > 0.008
    assert rises[1] < rises[0] / 5


@pytest.mark.slow
def test_cube_impacts_face_edge_corner_alike_tilted_not_and_forward_derivatives():
    """The contact law sees the overlap and R* of the volume-equivalent sphere (paper §2.2): a mirror-symmetric
    head-on impact of two cubes gives the same restitution face to face, edge to edge and corner to corner;
    faces turned 20 degrees make an oblique contact (friction, rotation) and another restitution. The
    forward-mode derivatives through the midway solve match central differences."""
    m = Material(surface_energy=0.0004)
    obs = pair_impact(m, [1.0], model="jkr", shape="cube", orientations=("face", "edge", "corner", "tilted"),
                      steps=400)  # separated by then: the restitutions of 800 steps to every digit
    assert obs.differentiation == "forward"
    assert obs.labels == ["face 1 m/s", "edge 1 m/s", "corner 1 m/s", "tilted 1 m/s"]
    # one compiled program, the forward-mode product (value, dE/dx . t): the values and each column of the Jacobian
    jvp = jit(lambda x, t: jax.jvp(lambda y: obs({"surface_energy": y[0], "restitution": y[1]}), (x,), (t,)))
    x0 = jnp.array([0.0004, 0.3])
    e, _ = (np.asarray(a) for a in jvp(x0, jnp.zeros(2)))
    assert 0.1 < e[0] < 0.35
    assert e[1] == pytest.approx(e[0], abs=2e-4) and e[2] == pytest.approx(e[0], abs=2e-4)
    assert abs(e[3] - e[0]) > 0.005
    for k, h in enumerate((4e-8, 1e-5)):
        column = np.asarray(jvp(x0, jnp.eye(2)[k])[1])
        step = h * jnp.eye(2)[k]
        fd = (np.asarray(jvp(x0 + step, jnp.zeros(2))[0]) - np.asarray(jvp(x0 - step, jnp.zeros(2))[0])) / (2 * h)
        assert column == pytest.approx(fd, rel=2e-3, abs=1e-3 * np.max(np.abs(fd)))


@pytest.mark.parametrize("kwargs, message", [
    ({"shape": "cylinder"}, r"shape 'cylinder' is not allowed: one of sphere, cube"),
    ({"shape": "cube", "orientations": ("sideways",)}, r"orientation 'sideways' is not allowed: one of face"),
    ({"phases": 0}, r"phases = 0 is not allowed: a whole number >= 1"),
    ({"speeds": [0.5, -1.0]}, r"impact speeds \[0.5, -1.0\] are not allowed"),
    ({"steps": 250}, r"steps = 250 is not allowed: a multiple of chunk = 100"),
])
def test_impact_errors_name_the_argument_and_what_is_allowed(kwargs, message):
    args = {"speeds": [1.0], **kwargs}
    with pytest.raises(ObservableError, match=message):
        pair_impact(Material(), args.pop("speeds"), **args)


@pytest.mark.parametrize("kwargs, message", [
    ({"overlaps": [1e-8, float("nan")]}, r"overlaps \[1e-08, nan\] are not allowed: give finite overlaps"),
    ({"overlaps": [-5e-8, 1e-8]}, r"each must exceed -start_gap"),
    ({"overlaps": [-1e-9]}, r"the largest must be > 0"),
    ({"overlaps": [1e-8], "rate": 0.0}, r"rate = 0.0 is not allowed: a positive speed"),
])
def test_pressed_pair_errors_name_the_argument_and_what_is_allowed(kwargs, message):
    with pytest.raises(ObservableError, match=message):
        pressed_pair(Material(), kwargs.pop("overlaps"), **kwargs)


def test_cli_fits_a_pressed_pair_to_a_reference_model(capsys, tmp_path):
    """--target-model: JKR only fitted to the force-displacement of JKR + vdW at 0.0004 J/m^2; the JSON keys."""
    from calibration.cli import main
    rc = main(["fit", "--observable", "pressed_pair", "--vary", "surface_energy=0.0008", "--target-model",
               "force_model.model=jkr+vdw", "material.surface_energy=0.0004", "--overlaps", "1e-9", "5e-9", "1e-8",
               "--json", "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"parameters", "fitted", "standard_error", "loss_initial", "loss_final", "iterations"}
    assert out["observable"] == "pressed_pair" and len(out["overlaps_m"]) == 6
    g = out["fitted"]["surface_energy"]
    assert 0.0004 < g < 0.002 and math.isfinite(out["standard_error"]["surface_energy"])
    assert out["loss_final"] < out["loss_initial"]
    assert (tmp_path / "fit.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["--target-model", "force_model.model=magic"], r"--target-model 'force_model.model=magic' is not allowed"),
    (["--target-model", "run.dt=1"], r"--target-model 'run.dt' is not allowed: only \[material\] keys"),
    (["--target-from", "restitution=0.3", "--target-model", "force_model.model=jkr"], r"give the target as one of"),
])
def test_cli_target_errors(capsys, argv, message):
    from calibration.cli import main
    assert main(["fit", "--vary", "restitution", *argv]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_cluster_compaction_first_window_gradient_matches_central_differences():
    """Early in the compaction (before the cluster rearranges) the pathwise derivative is the observable's;
    the plate force is positive (the cluster resists) and grows as the plate goes down."""
    from calibration.observables import cluster_compaction
    m = Material(surface_energy=0.0004)
    obs = cluster_compaction(m, count=8, steps=400, readings=2, seed=1)
    f = jit(lambda g: obs({"surface_energy": g}))
    F = np.asarray(f(0.0004))
    assert np.all(np.isfinite(F)) and F[1] > F[0] >= 0
    d = float(jit(jax.grad(lambda g: obs({"surface_energy": g})[0]))(0.0004))
    h = 1e-8  # the central difference converges on d as h shrinks (measured: 6.5e-4 apart at 4e-8, 4e-5 at 1e-8)
    fd = (float(f(0.0004 + h)[0]) - float(f(0.0004 - h)[0])) / (2 * h)
    assert d == pytest.approx(fd, rel=1e-4, abs=1e-6 * abs(F[0]) / 0.0004)


@pytest.mark.parametrize("kwargs, message", [
    ({"count": 1}, r"count = 1 is not allowed: a whole number >= 2"),
    ({"readings": 3}, r"readings = 3 is not allowed: a whole number >= 1 that divides the 8 chunks"),
    ({"count": 60}, r"count = 60 spheres do not fit loosely"),
])
def test_cluster_compaction_errors(kwargs, message):
    from calibration.observables import cluster_compaction
    args = {"steps": 800, **kwargs}
    with pytest.raises(ObservableError, match=message):
        cluster_compaction(Material(), height=6 * R if kwargs.get("count") == 60 else None,
                           travel=R if kwargs.get("count") == 60 else None, **args)


def test_a_resting_sphere_weighs_on_the_bottom_plate():
    """ForceResult.wall_force (and the state's record of it): a Hertz sphere settled on the floor under gravity
    presses on it with its weight, straight down; the lid, untouched, carries nothing."""
    from jaxdem.device.contact.force_model import ForceModel
    from jaxdem.device.domain import Domain
    from jaxdem.device.engine import make_engine
    from jaxdem.device.forces import compute_forces, make_params
    from jaxdem.device.shapes.sphere import make_spheres
    from jaxdem.device.step import rollout
    m = Material(restitution=0.1)
    domain = Domain(lx=20 * R, ly=20 * R, z_bottom=0.0, z_top=20 * R)
    eng = make_engine(domain, ForceModel("hertz"), max_radius=R, d_max=m.d_max, skin=0.3 * R)
    dt = 0.2 * rayleigh_time(R, m.density, m.youngs_modulus, m.poisson_ratio)
    prm = make_params(m, dt=dt, gravity=(0.0, 0.0, -9.81))
    sim = eng.initial_state(make_spheres(np.array([[10 * R, 10 * R, R]]), R, m.density), prm)
    sim = jit(lambda s: rollout(eng.step, s, prm, 40, 100))(sim)
    nb = sim.neighbors
    fr = compute_forces(domain, eng.model, eng.geometry, sim.particles, nb.i, nb.j, sim.tangential,
                        sim.wall_tangential, prm, 0.0)
    weight = float(sphere_mass(R, m.density)) * 9.81
    for on_walls in (fr.wall_force, sim.wall_force):
        assert np.asarray(on_walls[0]) == pytest.approx([0.0, 0.0, -weight], rel=1e-6, abs=1e-12 * weight)
        assert np.all(np.asarray(on_walls[1]) == 0.0)
