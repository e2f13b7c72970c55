"""Gradient-based calibration through DEM runs (calibration/fit.py, `jaxdem-calibrate fit`)."""
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from calibration.cli import main
from calibration.fit import FitError, Parameter, parse_vary, read_restitution_csv
from jaxdem.device.materials import Material


def test_bounded_parameters_never_leave_their_bounds_and_round_trip():
    p = Parameter("restitution", 0.3, 0.0, 1.0)
    for u in (-800.0, -30.0, 0.0, 30.0, 800.0):
        x = float(p.from_unbounded(jnp.asarray(u)))
        assert 0.0 <= x <= 1.0
    assert float(p.from_unbounded(p.to_unbounded(0.3))) == pytest.approx(0.3, rel=1e-12)
    q = Parameter("surface_energy", 0.004)  # (0, inf): log transform
    assert float(q.from_unbounded(jnp.asarray(-800.0))) >= 0.0
    assert float(q.from_unbounded(q.to_unbounded(0.004))) == pytest.approx(0.004, rel=1e-12)


def test_vary_and_bounds_errors_name_the_key_the_value_and_what_is_allowed():
    mat = Material()
    assert parse_vary("restitution", mat) == Parameter("restitution", mat.restitution, 0.0, 1.0)
    assert parse_vary("surface_energy=0.002:0.0001:0.1", mat) == Parameter("surface_energy", 0.002, 0.0001, 0.1)
    with pytest.raises(FitError, match=r"--vary 'stiffness' is not allowed: fit one of .*restitution"):
        parse_vary("stiffness", mat)
    with pytest.raises(FitError, match=r"restitution = 1.5 is not allowed: the start must lie strictly inside"):
        parse_vary("restitution=1.5", mat)
    with pytest.raises(FitError, match=r"use KEY, KEY=START or KEY=START:LO:HI"):
        parse_vary("restitution=0.5:0.1", mat)
    # the case file's spelling, material.KEY, is the same key; other sections are refused by name
    assert parse_vary("material.restitution=0.6", mat) == Parameter("restitution", 0.6, 0.0, 1.0)
    with pytest.raises(FitError, match=r"--vary 'force_model.model' is not allowed: only \[material\] keys"):
        parse_vary("force_model.model", mat)


@pytest.mark.parametrize("text, message", [
    ("speed,restitution\n0.1,0.3\n", r"column 'impact_speed_m_s' is missing"),
    ("impact_speed_mm_s,restitution\n100,0.3\n", r"found 'impact_speed_mm_s': give the speed in m/s"),
    ("impact_speed_m_s,restitution\n0.1,nan\n", r"line 2: impact speed 0.1 m/s, restitution nan are not allowed"),
    ("impact_speed_m_s,restitution\n0.1,high\n", r"line 2: .* must be numbers"),
    ("impact_speed_m_s,restitution\n", r"no data rows"),
])
def test_restitution_csv_errors_are_clear(tmp_path, text, message):
    path = tmp_path / "m.csv"
    path.write_text(text)
    with pytest.raises(FitError, match=message):
        read_restitution_csv(str(path))


def test_restitution_csv_is_read_in_its_units(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("restitution,impact_speed_m_s\n0.31,0.1\n0.29,0.5\n")
    v, e = read_restitution_csv(str(path))
    np.testing.assert_array_equal(v, [0.1, 0.5])
    np.testing.assert_array_equal(e, [0.31, 0.29])


@pytest.mark.slow
def test_fit_recovers_a_synthetic_restitution_through_dem_runs(tmp_path, capsys):
    """The restitution of the same model at e = 0.3 is fitted back within 1 %, by gradients through
    400-step pair impacts at two speeds (0.5 and 2 m/s: parted by then, the restitutions of 3 000 steps
    to 1e-13); spelled as a user would (material.KEY, no start: the material's 0.3 is the target,
    so the fit starts halfway to the bound, at 0.65, and says so)."""
    rc = main(["fit", "--observable", "pair_impact", "--vary", "material.restitution", "--target-from",
               "material.restitution=0.3", "--model", "hertz", "--speeds", "0.5", "2", "--steps", "400",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "restitution starts at the target value 0.3; fitting from 0.65 instead" in captured.err
    out = json.loads(captured.out)
    assert set(out) >= {"parameters", "fitted", "standard_error", "loss_initial", "loss_final", "iterations"}
    assert out["parameters"] == ["restitution"]
    assert out["fitted"]["restitution"] == pytest.approx(0.3, rel=0.01)
    assert out["loss_final"] < 1e-6 * out["loss_initial"] and out["iterations"] >= 2
    assert math.isfinite(out["standard_error"]["restitution"])
    assert (tmp_path / "fit.png").is_file() and json.load(open(tmp_path / "fit.json"))["fitted"] == out["fitted"]
    # the simulated restitution falls with the input one: the fit had something to match
    assert all(0.2 < e < 0.35 for e in out["target"])


@pytest.mark.slow
def test_dynamic_equivalent_refuses_speeds_where_every_pair_is_captured():
    """At 0.004 J/m^2 JKR + vdW captures paper-cube-sized spheres below 1 m/s: restitution 0 says nothing
    about gamma, so the fit is refused with the gamma and the speeds named."""
    from calibration.dynamic_equivalent import dynamic_equivalent
    with pytest.raises(ValueError, match=r"gamma = 0.004 captures every pair at the speeds \[0.1, 0.5\]"):
        dynamic_equivalent(0.004, [0.1, 0.5], steps=1200)


@pytest.mark.slow
def test_a_fast_rebound_is_not_read_as_a_capture_after_crossing_the_periodic_box():
    """Hertz pairs rebound with the material's restitution at any speed; at 3 m/s and e = 0.9 the two
    spheres part by ~0.4 mm in the run, far more than the 40-radius box across: the run's box is made
    long enough that they do not meet again through the periodic boundary (which read as e = 0)."""
    from calibration.observables import pair_impact
    from jaxdem.device.materials import Material
    e = np.asarray(pair_impact(Material(restitution=0.9), [0.5, 3.0], model="hertz", steps=3000)({}))
    assert e == pytest.approx([0.9, 0.9], rel=0.03)


@pytest.mark.slow
def test_fit_recovers_surface_energy_and_restitution_together():
    """Two parameters at once: JKR impacts at 0.3, 1 and 3 m/s, where the slow impact carries
    the surface energy (near capture) and the fast one the restitution; the same model at (0.0004, 0.3)
    fitted back from (0.001, 0.5) within 1 % each. 400 steps: every pair has separated by then (the
    restitutions at the start and the target equal those of 3 000 steps to 1e-8)."""
    from calibration.fit import fit
    from calibration.observables import pair_impact
    observe = pair_impact(Material(), [0.3, 1.0, 3.0], model="jkr", radius=1.8228e-6, steps=400)
    target = observe({"surface_energy": 0.0004, "restitution": 0.3})
    res = fit(observe, target, [Parameter("surface_energy", 0.001, 0.0, math.inf),
                                Parameter("restitution", 0.5, 0.0, 1.0)])
    assert res.fitted["surface_energy"] == pytest.approx(0.0004, rel=0.01)
    assert res.fitted["restitution"] == pytest.approx(0.3, rel=0.01)
    assert res.loss_final < 1e-6 * res.loss_initial


@pytest.mark.slow
def test_fit_recovers_a_jkr_surface_energy_of_0_004_through_impacts():
    """A synthetic check of the surface energy: JKR at 0.004 J/m^2, impacts in its rebound regime
    (2.5-3.5 m/s, below it every pair is captured and says nothing), started from 0.008; within 1 %."""
    from calibration.fit import fit
    from calibration.observables import pair_impact
    observe = pair_impact(Material(), [2.5, 3.0, 3.5], model="jkr", radius=1.8228e-6, steps=400)
    target = np.asarray(observe({"surface_energy": 0.004}))  # the fit's residuals run this program too
    assert np.all(target > 0.05)  # rebounds: the speeds see the surface energy
    res = fit(observe, target, [Parameter("surface_energy", 0.008, 0.0, 0.1)])
    assert res.fitted["surface_energy"] == pytest.approx(0.004, rel=0.01)
    assert res.loss_final < 1e-3 * res.loss_initial
