"""Pair potentials and equivalent surface energies (paper §2.5, §3, Table 3)."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from calibration.cli import main as calibrate
from calibration.equivalent import CalibrationError, equivalent_surface_energy
from calibration.pair_potential import (equilibrium_overlap, normal_force, pair_system, potential_energy,
                                        well_depth)
from jaxdem.device._pytree import replace
from jaxdem.device.materials import Material

MAT = Material()  # the paper's Table 1
R = 1.82e-6


@pytest.mark.parametrize("gamma, expected", [(0.0004, 0.00105), (0.004, 0.0105)])
def test_table_3(gamma, expected):
    assert float(equivalent_surface_energy(gamma, MAT, R)) == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("model", ["jkr", "jkr+vdw"])
def test_force_is_minus_gradient_of_potential(model):
    s = pair_system(MAT, R, gamma=0.004)
    dU = jax.vmap(jax.grad(lambda d: potential_energy(model, d, s)))
    d = jnp.concatenate([jnp.linspace(-9.9e-7, -1e-10, 50), jnp.linspace(1e-10, 2e-7, 50)])
    np.testing.assert_allclose(np.asarray(dU(d)), np.asarray(normal_force(model, d, s)), rtol=1e-9, atol=1e-22)
    # against central finite differences of U itself
    h = 1e-12
    fd = (potential_energy(model, d + h, s) - potential_energy(model, d - h, s)) / (2 * h)
    np.testing.assert_allclose(np.asarray(fd), np.asarray(normal_force(model, d, s)), rtol=1e-4,
                               atol=1e-6 * float(jnp.max(jnp.abs(normal_force(model, d, s)))))


@pytest.mark.parametrize("model", ["jkr", "jkr+vdw"])
def test_potential_is_continuous_at_contact_and_cut_off(model):
    s = pair_system(MAT, R, gamma=0.004)
    eps = 1e-18
    for x in (0.0, -float(s.d_max)):
        lo, hi = float(potential_energy(model, x - eps, s)), float(potential_energy(model, x + eps, s))
        assert abs(hi - lo) <= 1e-6 * float(well_depth(model, s))  # a jump would be O(W)
    assert float(potential_energy(model, -2e-6, s)) == 0.0


def test_equilibrium_is_where_the_force_vanishes():
    for model in ("jkr", "jkr+vdw"):
        s = pair_system(MAT, R, gamma=0.004)
        d = equilibrium_overlap(model, s)
        assert float(d) > 0
        f_scale = 3 * np.pi * 0.004 * float(s.r_eff)
        assert abs(float(normal_force(model, d, s))) < 1e-10 * f_scale
        # and it is the minimum of U
        assert float(potential_energy(model, d, s)) < float(potential_energy(model, d * 1.01, s))
        assert float(potential_energy(model, d, s)) < float(potential_energy(model, d * 0.99, s))


def test_solve_converges_over_the_range_and_round_trips():
    gammas = jnp.geomspace(1e-5, 1e-1, 9)
    for E in (1e6, 1e8, 1e10):
        mat = replace(MAT, youngs_modulus=E)
        ge = equivalent_surface_energy(gammas, mat, R)  # raises if any solve did not converge
        back = equivalent_surface_energy(ge, mat, R, source="jkr", target="jkr+vdw")
        np.testing.assert_allclose(np.asarray(back), np.asarray(gammas), rtol=1e-9)
        w_src = jax.vmap(lambda g: well_depth("jkr+vdw", pair_system(mat, R, gamma=g)))(gammas)
        w_eq = jax.vmap(lambda g: well_depth("jkr", pair_system(mat, R, gamma=g)))(ge)
        np.testing.assert_allclose(np.asarray(w_eq), np.asarray(w_src), rtol=1e-9)


@pytest.mark.parametrize("name", ["gamma", "youngs_modulus", "poisson_ratio", "d_min", "radius"])
def test_derivatives_match_finite_differences(name):
    base = {"gamma": 0.004, "youngs_modulus": 5e6, "poisson_ratio": 0.3, "d_min": 1.65e-10, "radius": R}

    def f(x):
        kw = dict(base, **{name: x})
        mat = replace(MAT, youngs_modulus=kw["youngs_modulus"], poisson_ratio=kw["poisson_ratio"], d_min=kw["d_min"])
        return equivalent_surface_energy(kw["gamma"], mat, kw["radius"], check=False)

    x0 = base[name]
    g = float(jax.grad(f)(x0))
    h = 1e-5 * x0
    fd = float((f(x0 + h) - f(x0 - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-5)


def test_clear_errors():
    with pytest.raises(CalibrationError, match="gamma"):
        equivalent_surface_energy(-0.001, MAT, R)
    with pytest.raises(CalibrationError, match="hertz"):
        equivalent_surface_energy(0.004, MAT, R, source="hertz")
    assert float(equivalent_surface_energy(0.0, MAT, R)) == 0.0  # cohesionless stays cohesionless


def test_cli_equivalent_json(capsys):
    assert calibrate(["equivalent", "--gamma", "0.0004", "0.004", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    keys = {"gamma_source", "gamma_equivalent", "ratio", "well_depth_source_J", "well_depth_equivalent_J",
            "equilibrium_overlap_source_m", "equilibrium_overlap_equivalent_m", "note"}
    assert all(set(r) == keys for r in rows)
    assert rows[0]["gamma_equivalent"] == pytest.approx(0.00105, rel=0.01)
    assert rows[1]["ratio"] == pytest.approx(2.62, abs=0.01)


def test_cli_curves_and_sweep_write_figures(tmp_path, capsys):
    assert calibrate(["curves", "--gamma", "0.004", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "potential_gamma_0.004.png").stat().st_size > 1000
    rows = np.loadtxt(tmp_path / "potential_gamma_0.004.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 3 and rows[:, 1].min() < 0
    assert calibrate(["sweep", "--param", "E", "--values", "1e6", "1e8", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "sweep_youngs_modulus.png").exists()
    assert calibrate(["sweep", "--param", "colour", "--values", "1", "--out", str(tmp_path)]) == 2


def test_cli_superquadric_uses_volume_equivalent_radius(capsys):
    assert calibrate(["equivalent", "--gamma", "0.004", "--json", "--superquadric", "1.5e-6", "1.5e-6", "1.5e-6",
                      "8", "8"]) == 0
    cube = json.loads(capsys.readouterr().out)[0]
    assert calibrate(["equivalent", "--gamma", "0.004", "--json", "--radius", "1.8228e-6"]) == 0
    sphere = json.loads(capsys.readouterr().out)[0]
    assert cube["gamma_equivalent"] == pytest.approx(sphere["gamma_equivalent"], rel=1e-4)


@pytest.mark.slow
def test_verify_runs_both_models_and_reports(tmp_path):
    from calibration.verify import default_case_path, verify_case
    spheres = tmp_path / "spheres.toml"  # the default cube case with its superquadric keys taken out
    spheres.write_text("\n".join(line for line in open(default_case_path()).read().splitlines()
                                 if line.split("=")[0].strip() not in ("a", "b", "c", "n1", "n2")))
    rep = verify_case(str(spheres), str(tmp_path / "out"), seeds=3, overrides=[
        'particles.shape="sphere"', "particles.radius=1.8228e-6", "particles.count=40", "domain.lz=70e-6", "run.duration=1.4e-4",
        "run.chunk_steps=500"], figures=False)  # the report's numbers (the figures: the run and sweep tests)
    assert rep["gamma_jkr_equivalent"] == pytest.approx(0.0105, rel=0.01)
    assert set(rep["runs"]) == {"jkr+vdw", "jkr"}
    for r in rep["runs"].values():
        phi = [s["bed_packing_fraction"] for s in r["seeds"]]
        assert [s["seed"] for s in r["seeds"]] == [0, 1, 2] and len(set(phi)) == 3  # three different pours
        assert r["bed_packing_fraction_mean"] == pytest.approx(np.mean(phi), rel=1e-12)
        assert r["bed_packing_fraction_sem"] == pytest.approx(np.std(phi, ddof=1) / np.sqrt(3), rel=1e-9)
        hist = np.asarray(r["coordination_histogram"])
        assert np.dot(np.arange(len(hist)), hist) == pytest.approx(r["mean_coordination"], rel=1e-12)
    a, b = rep["runs"]["jkr+vdw"], rep["runs"]["jkr"]
    diff = b["bed_packing_fraction_mean"] - a["bed_packing_fraction_mean"]
    se = np.hypot(a["bed_packing_fraction_sem"], b["bed_packing_fraction_sem"])
    assert rep["packing_fraction_difference"] == diff and rep["combined_standard_error"] == pytest.approx(se)
    assert rep["verdict"] == ("equivalent" if abs(diff) <= 2 * se else "not equivalent")
    assert (tmp_path / "out" / "report.json").exists()

def test_verify_refuses_a_bad_jkr_surface_energy_before_any_run(tmp_path):
    from calibration.verify import verify_case
    with pytest.raises(ValueError, match=r"jkr_surface_energy = -0.001 is not allowed: a finite value >= 0"):
        verify_case(None, str(tmp_path / "out"), seeds=2, jkr_surface_energy=-0.001)
    assert not (tmp_path / "out").exists()  # nothing prepared, nothing lost


def test_the_equivalent_across_sizes_is_the_pair_potentials_at_each_classes_r_star(capsys):
    """Per pair of size classes: gamma' of the equal-sphere pair of radius 2 R*; one size: the equivalent of
    the radius itself; the weights of a random bed are n_a n_b (r_a + r_b)^2 (n_a^2 / 2 within a class); from a
    bed's touching pairs they
    are the pairs counted; the CLI prints the chosen value for a case."""
    from calibration.equivalent import equivalent_surface_energy
    from calibration.equivalent_sizes import contact_weights_counted, equivalent_over_sizes
    import os
    mat = Material()
    one = equivalent_over_sizes(0.004, mat, np.full(10, 3.64e-6), classes=2)
    assert one["gamma_equivalent_chosen"] == pytest.approx(float(equivalent_surface_energy(0.004, mat, 1.82e-6)),
                                                           rel=1e-10)
    sizes = np.r_[np.full(30, 2e-6), np.full(10, 6e-6)]
    rep = equivalent_over_sizes(0.004, mat, sizes, classes=2)
    rows = {(r["class_a"], r["class_b"]): r for r in rep["pairs"]}
    r_star = 1e-6 * 3e-6 / 4e-6
    assert rows[(0, 1)]["r_star_m"] == pytest.approx(r_star, rel=1e-12)
    assert rows[(0, 1)]["gamma_equivalent"] == pytest.approx(
        float(equivalent_surface_energy(0.004, mat, 2 * r_star)), rel=1e-10)
    w = {(0, 0): 30.0 * 30 / 2 * 2e-6**2, (0, 1): 30.0 * 10 * 4e-6**2, (1, 1): 10.0 * 10 / 2 * 6e-6**2}  # pairs x (r + r)^2
    total = sum(w[k] for k in ((0, 0), (0, 1), (1, 1)))
    for k in ((0, 0), (0, 1), (1, 1)):
        assert rows[k]["weight"] == pytest.approx(w[k] / total, rel=1e-12)
    lo, hi = rep["gamma_equivalent_range"]
    assert lo <= rep["gamma_equivalent_chosen"] <= hi
    counted = contact_weights_counted(np.array([[0, 1], [0, 35], [31, 35], [2, 3]]),
                                      np.r_[np.zeros(30, int), np.ones(10, int)], 2)
    np.testing.assert_allclose(counted, [[0.5, 0.25], [0.0, 0.25]])
    case = os.path.join(os.path.dirname(__file__), "..", "cases", "mini", "psd_lognormal_cubes.toml")
    assert calibrate(["equivalent", "--case", case, "--classes", "2"]) == 0  # 3 pairs of classes, as above
    assert "chosen (contact-weighted geometric mean): gamma_eq = 0.0104" in capsys.readouterr().out


def test_a_calibration_run_that_blows_up_is_one_line_naming_its_failure_file(monkeypatch, capsys):
    import calibration.cli as cli
    from jaxdem.device.engine import SimulationFailure

    def blown_up(args):
        raise SimulationFailure("batch member 2 (runs/v/seed=2): overlap beyond the allowed fraction of the radius",
                                84840, 45, None, "runs/v/seed=2/checkpoint_failure.h5")
    monkeypatch.setattr(cli, "cmd_verify", blown_up)
    assert cli.main(["verify", "--out", "runs/v"]) == 3
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "seed=2" in err and "Traceback" not in err
