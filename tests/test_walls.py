"""Walls as contact partners with prescribed motions (jaxdem/device/walls.py): the motions in closed form,
a sphere on a tapped floor (the position the floor takes, the force it records), moving walls from a case
file, and their validation."""
import math

import jax
import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem.device.contact.force_model import ForceModel
from jaxdem.device.domain import Domain
from jaxdem.device.engine import make_engine
from jaxdem.device.forces import make_params
from jaxdem.device.materials import Material, sphere_mass
from jaxdem.device.shapes.sphere import make_spheres
from jaxdem.device.walls import Motion, floor_and_lid
from jaxdem.host.config import ConfigError, load_case
from jaxdem.host.io import load_run
from jaxdem.host.runner import run_case

from helpers import R, SMALL_CASE


def _at(motion, t):
    s, v = motion.at(t)
    return float(s), float(v)


def test_motions_in_closed_form():
    vel = Motion("velocity", speed=0.2, start=1e-3, stop=3e-3)
    assert _at(vel, 0.5e-3) == (0.0, 0.0)
    assert _at(vel, 2e-3) == pytest.approx((0.2e-3, 0.2))
    assert _at(vel, 5e-3) == pytest.approx((0.4e-3, 0.0))  # stopped where it got to
    sin = Motion("sinusoid", amplitude=2e-6, frequency=1e3)
    assert _at(sin, 0.0) == (0.0, 0.0)  # from rest at its place
    assert _at(sin, 0.5e-3)[0] == pytest.approx(2e-6) and _at(sin, 1e-3)[0] == pytest.approx(0.0, abs=1e-18)
    h = 1e-9
    for t in (0.1e-3, 0.3e-3, 0.7e-3):  # the velocity is the displacement's derivative
        assert _at(sin, t)[1] == pytest.approx((_at(sin, t + h)[0] - _at(sin, t - h)[0]) / (2 * h), rel=1e-6)
    g = 1e4
    taps = Motion("taps", amplitude=1e-6, frequency=2e3, lift_time=1e-4, taps=2, start=1e-4, drop_gravity=g)
    fall = math.sqrt(2 * 1e-6 / g)  # 1.41e-5 s
    assert _at(taps, 0.5e-4) == (0.0, 0.0)
    assert _at(taps, 1.5e-4) == pytest.approx((0.5e-6, 1e-2))  # half way up, at the lift speed
    assert _at(taps, 2e-4 + 0.5 * fall) == pytest.approx((1e-6 - 0.5 * g * (0.5 * fall) ** 2, -g * 0.5 * fall))
    assert _at(taps, 2e-4 + fall - 1e-12)[1] == pytest.approx(-math.sqrt(2 * g * 1e-6), rel=1e-6)  # impact speed
    assert _at(taps, 4e-4) == (0.0, 0.0)  # resting between taps
    assert _at(taps, 6.5e-4) == pytest.approx((0.5e-6, 1e-2))  # the second tap
    assert _at(taps, 1.2e-3) == (0.0, 0.0)  # after the last one
    assert taps.tap_times() == pytest.approx([2e-4 + fall, 7e-4 + fall])


@pytest.mark.slow
def test_a_sphere_on_a_tapped_floor_rides_it_and_the_floor_records_its_weight():
    """A Hertz sphere resting on a floor that taps: at rest and while lifted at constant speed the floor
    carries the sphere's weight and the sphere sits on it where the floor is (the motion's s(t)); while
    the floor falls freely the sphere, thrown up by the lift, is off it (no force); after the taps it
    rests on the floor again with its weight."""
    m = Material(restitution=0.1)
    g = 1e4  # a strong gravity: a drop of 1e-6 m takes 1.4e-5 s
    motion = Motion("taps", amplitude=1e-6, frequency=1e4, lift_time=4e-5, taps=2, start=4e-5, drop_gravity=g)
    domain = Domain(lx=20 * R, ly=20 * R, z_bottom=0.0, z_top=20 * R, walls=floor_and_lid(0.0, 20 * R, floor=motion))
    eng = make_engine(domain, ForceModel("hertz"), max_radius=R, d_max=m.d_max, skin=0.3 * R)
    dt = 2e-8
    prm = make_params(m, dt=dt, gravity=(0.0, 0.0, -g))
    chunk = 100  # 2e-6 s
    sim = eng.initial_state(make_spheres(np.array([[10 * R, 10 * R, R]]), R, m.density), prm, chunk_steps=chunk)
    weight = float(sphere_mass(R, m.density)) * g
    rows = []
    for _ in range(120):  # 2.4e-4 s: rest, two taps, rest
        sim = eng.advance(sim, prm, chunk)
        t = int(sim.step) * dt
        rows.append((t, float(motion.at(t)[0]), float(sim.particles.position[0, 2]), -float(sim.wall_force[0, 2])))
    t, s, z, load = map(np.asarray, zip(*rows))
    rest = t < motion.start
    settled = rest & (t > 0.5 * motion.start)
    delta = R - z[settled].mean()  # the Hertz overlap under the weight
    assert load[settled] == pytest.approx(weight, rel=1e-3)
    lifting = (t - motion.start > 0.5 * motion.lift_time) & (t - motion.start < motion.lift_time)  # first tap
    assert np.all(s[lifting] > 0.4e-6) and np.all(np.diff(s[lifting]) > 0)
    assert z[lifting] - s[lifting] == pytest.approx(R - delta, abs=2e-3 * R)  # on the floor, where it is
    assert load[lifting] == pytest.approx(weight, rel=0.05)  # constant speed: the weight alone
    fall_start = motion.start + motion.lift_time
    falling = (t > fall_start + 2e-6) & (t < fall_start + 1.2e-5)
    assert np.all(load[falling] == 0.0) and np.all(z[falling] - s[falling] > R)  # off the floor
    after = t > 2.0e-4
    assert np.all(s[after] == 0.0)
    assert load[after][-5:] == pytest.approx(weight, rel=1e-3)
    assert z[after][-5:] == pytest.approx(R - delta, abs=1e-3 * R)


@pytest.mark.slow
@pytest.mark.parametrize("walls, expect", [
    ('[floor]\nmotion = "taps"\namplitude = 2e-6\nfrequency = 2e4\nlift_time = 2e-5\ntaps = 3\nstart = 5e-6\n'
     '[lid]\nmotion = "sinusoid"\namplitude = 3e-6\nfrequency = 5e4\n', ("taps", "sinusoid")),
    ('[lid]\nmotion = "velocity"\nspeed = 0.5\nstart = 1e-5\nstop = 1.5e-5\n', ("fixed", "velocity")),
])
def test_a_case_moves_its_walls_and_records_where_they_are(tmp_path, walls, expect):
    """Each prescribed motion from a case file: run.h5's time series holds the floor's and the lid's heights
    as the motion puts them, and the normal force of the particles on each."""
    text = SMALL_CASE.replace("[domain]\n", "[domain]\ngravity = [0.0, 0.0, -1.0e4]\n") + walls
    case = load_case(text, is_text=True)
    assert (case["floor"]["motion"], case["lid"]["motion"]) == expect
    out = tmp_path / "run"
    run_case(case, str(out), make_figures=False)
    ts = load_run(str(out)).timeseries
    motions = case.resolved.wall_motions
    for name, base, sign in (("floor", 0.0, 1.0), ("lid", case["domain"]["lz"], -1.0)):
        want = [base + sign * float(motions[name].at(t)[0]) for t in ts["time"]]
        np.testing.assert_allclose(ts[f"{name}_z"], want, rtol=0, atol=1e-15)
        assert np.all(np.isfinite(ts[f"{name}_force"]))
    moving = [name for name in ("floor", "lid") if motions[name].moves]
    assert all(np.ptp(ts[f"{name}_z"]) > 0 for name in moving)
    assert np.max(np.abs(ts["floor_force"])) > 0  # the poured, adhesive spheres press on (or pull at) the floor


@pytest.mark.parametrize("walls, words", [
    ('[floor]\nmotion = "velocity"\nspeed = 0.1\nfrequency = 3.0\n', ["[floor] frequency", "does not apply"]),
    ('[floor]\nmotion = "taps"\namplitude = 1e-6\nfrequency = 1e4\nlift_time = 1e-5\ntaps = 2\n',
     ["[floor] frequency", "more than its period"]),
    ('[floor]\nmotion = "velocity"\nspeed = -0.1\n', ["[floor] speed", "below z = 0"]),
    ('[lid]\nmotion = "velocity"\nspeed = 10.0\n', ["[floor], [lid]", "less than a particle"]),
    ('[lid]\nmotion = "sinusoid"\namplitude = 1e-6\n', ["[lid] frequency", "needs frequency != 0"]),
    ('[lid]\nmotion = "spin"\n', ["[lid] motion", "spin", "one of"]),
])
def test_wall_motions_are_validated(walls, words):
    with pytest.raises(ConfigError) as exc:
        load_case(SMALL_CASE + walls, is_text=True)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_fixed_walls_are_the_papers_floor_and_lid():
    """Without [floor] / [lid] the domain's walls are the adhesive floor and the contact-only lid, fixed,
    and a fully periodic box has none."""
    from jaxdem.host.case_engine import domain_of
    case = load_case(SMALL_CASE, is_text=True)
    floor, lid = domain_of(case).wall_list
    assert (floor.name, floor.normal, floor.attracts, floor.motion.moves) == ("floor", (0.0, 0.0, 1.0), True, False)
    assert (lid.name, lid.point[2], lid.normal, lid.attracts) == ("lid", case["domain"]["lz"], (0.0, 0.0, -1.0), False)
    assert Domain(lx=1.0, ly=1.0, periodic_z=True).wall_list == ()
    assert jax.tree.leaves(domain_of(case)) == [domain_of(case)]  # static: hashed into the compiled step
