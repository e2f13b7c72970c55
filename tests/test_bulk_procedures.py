"""Bulk procedures on a case: tapping ([tapping]: the taps' times and their checks, the tap's impulse, a tapped
cohesionless bed that densifies, measured before each tap, with its Hausner ratio) and compaction by the lid
(the stress against the packing; at rest the floor carries the lid's load and the bed's weight)."""
import json
import math

import numpy as np
import pytest

from jaxdem.host.config import ConfigError, load_case

TAPPED = """
[run]
name = "tapped"
duration = {duration}
chunk_steps = 500
snapshots = 0
progress = false
[material]
friction = 0.5
[force_model]
model = "jkr"
[particles]
count = {count}
[domain]
lx = 20e-6
ly = 20e-6
lz = 30e-6
gravity = [0.0, 0.0, -9.81e4]
[insertion]
z_min = 0.0
z_max = 29e-6
v_ad = 0.2
v_vf = 0.1
[tapping]
taps = {taps}
height = {height}
start = {start}
interval = {interval}
"""  # cohesionless spheres (JKR at gamma = 0: Hertz) under 10^4 g: a bed that settles within a few chunks
G = 9.81e4


def tapped_case(duration=4e-4, count=120, taps=6, height=4e-7, start=1e-4, interval=5e-5, extra="", **swap):
    text = TAPPED.format(duration=duration, count=count, taps=taps, height=height, start=start, interval=interval)
    for a, b in swap.items():
        text = text.replace(a, b)
    return load_case(text + extra, is_text=True)


def test_taps_fall_on_chunk_boundaries_every_interval():
    from jaxdem.host.tapping import tap_chunks_of, tap_speed_of
    case = tapped_case()
    chunk = 500 * case.resolved.dt
    first, every = round(1e-4 / chunk), round(5e-5 / chunk)
    assert case.resolved.tap_times[:6] == tuple((first + i * every) * chunk for i in range(6))
    assert case.resolved.tap_times[-1] == (first + 6 * every) * chunk  # the end of the last tap's rest
    assert tap_chunks_of(case) == {first + i * every: i for i in range(7)}
    assert tap_speed_of(case) == pytest.approx(math.sqrt(2 * G * 4e-7), rel=1e-14)


@pytest.mark.parametrize("kw, says", [
    (dict(interval=0.0), "interval = 0.0 is not allowed"),
    (dict(duration=3.5e-4), "duration = 0.00035 is not allowed with [tapping] taps = 6"),
    (dict(swap={"-9.81e4]": "0.0]"}), "without gravity along z"),
])
def test_tapping_keys_are_checked_by_name(kw, says):
    kw = dict(kw)
    swap = kw.pop("swap", {})
    with pytest.raises(ConfigError) as e:
        tapped_case(**kw, **swap)
    assert says in str(e.value), str(e.value)


def test_a_tap_moves_every_active_particle_down_at_the_drop_speed():
    from jaxdem.device._pytree import pytree_dataclass, replace
    from jaxdem.device.shapes.sphere import make_spheres
    from jaxdem.host.tapping import tap

    @pytree_dataclass
    class State:  # what a tap reads of a SimState: its particles
        particles: object
    p = make_spheres([[5e-6, 5e-6, 5e-6], [15e-6, 15e-6, 5e-6], [25e-6, 5e-6, 5e-6]], 1.82e-6, 2730.0,
                     velocity=[[0.0, 0.0, 0.1], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], active=[True, True, False])
    v = np.asarray(tap(State(p), 0.25).particles.velocity)
    np.testing.assert_array_equal(v[:, :2], 0.0)
    np.testing.assert_allclose(v[:, 2], [0.1 - 0.25, -0.25, 0.0], rtol=1e-15)


@pytest.mark.slow
def test_a_tapped_bed_densifies_and_the_lid_then_compacts_it(tmp_path):
    """One run of the lab's sequence: a pour, 4 taps (each measured before; 0.28 m/s, the drop of 0.4 um under
    10^4 g), then the lid pressed at 0.2 m/s from the top to 11.5 um and held. Seeds 0, 1, 2 of this bed
    (taps only) gave Hausner ratios 1.017, 1.022, 1.030 after 4 taps (1.024, 1.031, 1.035 after 6), the packing
    rising at every tap from 0.601-0.603 poured, so > 1.01 is far outside the poured bed's scatter; at rest
    under the lid the floor carries the lid's load plus the bed's weight."""
    from jaxdem.host.io import load_run
    from jaxdem.host.runner import run_case
    lid_start, speed, stop_z = 3.3e-4, 0.2, 11.5e-6
    stop = lid_start + (30e-6 - stop_z) / speed
    case = tapped_case(duration=stop + 1e-4, taps=4, extra=f'[lid]\nmotion = "velocity"\nspeed = {speed}\nstart = {lid_start}\n'
                                                   f"stop = {stop}\n")
    run_case(case, str(tmp_path / "run"), make_figures=True)
    a = json.load(open(tmp_path / "run" / "analysis.json"))
    assert a["tap_count"] == list(range(5))  # before each of the 4 taps, and after the last one's rest
    phi = np.asarray(a["tapped_bed_packing_series"])
    assert a["poured_bed_packing"] == phi[0] and a["tapped_bed_packing"] == phi[-1]
    assert a["hausner_ratio"] == pytest.approx(phi[-1] / phi[0], rel=1e-12)
    assert a["hausner_ratio"] > 1.01, phi  # the taps compacted the bed
    # the compaction: packing from the lid's start (loose: the lid far above) to the bed pressed
    packing, stress = np.asarray(a["compaction_packing"]), np.asarray(a["compaction_stress_pa"])
    area = 20e-6 * 20e-6
    assert packing[0] < 0.4 and packing[-1] > phi[-1]  # pressed beyond the tapped packing
    assert np.all(stress[packing < 0.5] == 0) and stress[-1] > 1e3  # no load until the lid meets the bed
    ts = load_run(str(tmp_path / "run")).timeseries
    m = 120 * case["material"]["density"] * 4 / 3 * math.pi * 1.82e-6**3
    balance = (np.asarray(ts["floor_force"][-3:]) - np.asarray(ts["lid_force"][-3:])) / (m * G)
    assert np.asarray(ts["lid_force"][-1]) > 5 * m * G  # the lid's load is many times the weight
    assert abs(np.mean(balance) - 1) < 0.1, balance  # F_floor = F_lid + m g at rest
    for fig in ("tapped.png", "compaction.png"):
        assert (tmp_path / "run" / fig).exists()
