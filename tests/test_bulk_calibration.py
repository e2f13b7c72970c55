"""`jaxdem-calibrate bulk`: the sequential design's interval covers a hidden truth as often as it says, the
design stops at its width or budget, resumes from points.json, and bad input is named. The responses here
are cheap stand-ins with the noise of a seeded ensemble (a linear Hausner ratio against the parameter, seed
scatter 0.01): what is tested is the design, not a run."""
import json
import re

import numpy as np
import pytest

from calibration.bulk import Target, Vary, calibrate, design, parse_target, parse_vary
from helpers import SMALL_CASE


def hausner(x):
    return 1.05 + 0.2 * x


def test_the_95_percent_interval_covers_a_hidden_truth_in_at_least_17_of_20_designs():
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(20):
        truth = rng.uniform(0.2, 0.8)
        measured = hausner(truth) + rng.normal(0, 0.01)  # the measurement, SD 0.01

        def evaluate(x):
            return {"hausner": hausner(x) + rng.normal(0, 0.01, 3)}  # 3 seeds of a design point
        rep = design(evaluate, Vary("material.x", 0.0, 1.0, False), [Target("hausner", measured, 0.01)], 3,
                     budget=27)
        lo, hi = rep["interval_95"]
        hits += lo <= truth <= hi
        assert rep["simulations"] <= 27 and rep["stopped_by"] == "budget"
    assert hits >= 17, hits


def test_the_design_stops_at_its_width_and_narrows_with_the_measurements_sd():
    rng = np.random.default_rng(1)

    def evaluate(x):
        return {"hausner": hausner(x) + rng.normal(0, 0.002, 3)}
    wide = design(evaluate, Vary("material.x", 0.0, 1.0, False), [Target("hausner", hausner(0.4), 0.02)], 3, budget=30)
    narrow = design(evaluate, Vary("material.x", 0.0, 1.0, False), [Target("hausner", hausner(0.4), 0.002)], 3,
                    budget=60, width=0.05)
    w = lambda r: r["interval_95"][1] - r["interval_95"][0]  # noqa: E731
    assert narrow["stopped_by"] == "interval width" and w(narrow) <= 0.05 and narrow["simulations"] < 60
    assert w(wide) > 0.2  # SD 0.02 over a slope of 0.2: +-0.2 at 95 %, whatever the runs
    assert narrow["interval_95"][0] <= 0.4 <= narrow["interval_95"][1]
    grid = design(evaluate, Vary("material.x", 0.0, 1.0, False), [Target("hausner", hausner(0.4), 0.002)], 3,
                  budget=30, strategy="grid")
    u = np.sort([q["u"] for q in grid["points"]])
    gaps = np.diff(u)  # the plain search refines the grid evenly, whatever the posterior: 10 points on 1/16ths
    assert len(u) == 10 and np.allclose(u * 16, np.round(u * 16)) and gaps.max() <= 2 * gaps.min()


def test_bulk_writes_its_report_resumes_from_its_points_and_names_bad_input(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(SMALL_CASE)
    calls = []
    rng = np.random.default_rng(2)

    def evaluate(x):  # x: the surface energy; a stand-in: the poured packing falls with cohesion
        calls.append(x)
        return {"poured": 0.5 - 20.0 * x + rng.normal(0, 0.003, 3)}
    args = dict(seeds=3, out_dir=str(tmp_path / "out"), evaluate=evaluate)
    vary, target = ["material.surface_energy=0.0:0.01"], ["poured=0.45+-0.01"]
    first = calibrate(str(case), vary, target, budget=12, **args)
    assert len(calls) == 4 and first["simulations"] == 12
    for f in ("report.json", "report.png", "points.json"):
        assert (tmp_path / "out" / f).exists()
    rep = json.load(open(tmp_path / "out" / "report.json"))
    assert rep["interval_95"][0] <= 0.0025 <= rep["interval_95"][1] and len(rep["points"]) == 4
    again = calibrate(str(case), vary, target, budget=18, resume=True, **args)
    assert len(calls) == 6 and again["simulations"] == 18  # the 4 stored points reused, 2 new ones run
    with pytest.raises(ValueError, match="--resume: the design in .* differs in targets"):
        calibrate(str(case), vary, ["poured=0.40+-0.01"], budget=24, resume=True, **args)
    with pytest.raises(ValueError, match="holds a design already"):
        calibrate(str(case), vary, target, budget=12, **args)
    with pytest.raises(ValueError, match="this design varies one or two parameters"):
        calibrate(str(case), vary + ["material.friction=0.1:0.5", "material.restitution=0.2:0.5"], target,
                  out_dir=str(tmp_path / "three"))
    with pytest.raises(ValueError, match="is given twice"):
        calibrate(str(case), vary + vary, target, out_dir=str(tmp_path / "twice"))
    with pytest.raises(ValueError, match="--budget 6 is not allowed: the first design needs 3 points of 3 seeds"):
        calibrate(str(case), vary, target, budget=6, seeds=3, out_dir=str(tmp_path / "small"), evaluate=evaluate)
    with pytest.raises(ValueError, match="surface_energy = -1.0 is not allowed"):
        calibrate(str(case), ["material.surface_energy=-1:0.01"], target, out_dir=str(tmp_path / "neg"))


@pytest.mark.parametrize("text, says", [("packing=0.5+-0.01", "NAME one of"), ("hausner=1.2", "NAME=VALUE+-SD"),
                                        ("hausner=1.2+-0", "standard deviation > 0")])
def test_targets_are_checked(text, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        parse_target(text)


def test_a_range_over_more_than_a_factor_10_is_scaled_in_log():
    v = parse_vary("material.surface_energy=0.0001:0.01")
    assert v.log and v.x(0.5) == pytest.approx(0.001, rel=1e-12)
    with pytest.raises(ValueError, match="need finite LO < HI"):
        parse_vary("material.friction=0.5:0.1")


def test_two_parameters_on_a_ridge_are_not_identified_by_one_target_and_are_by_a_second():
    """A stand-in response on which poured packing depends on x1 + x2 only (a ridge: either parameter can make
    up for the other) and the Hausner ratio on x1 - x2: from poured density alone neither parameter is
    identified and the posterior lies along the ridge; with the Hausner ratio both are, around the truth."""
    from calibration.bulk import joint_design
    rng = np.random.default_rng(5)
    poured = lambda x: 0.60 - 0.05 * (x[0] + x[1])  # noqa: E731
    ratio = lambda x: 1.10 + 0.10 * (x[0] - x[1])  # noqa: E731

    def evaluate(x):
        return {"poured": poured(x) + rng.normal(0, 0.002, 3), "hausner": ratio(x) + rng.normal(0, 0.004, 3)}
    varies = [Vary("material.surface_energy", 0.0, 1.0, False), Vary("material.rolling_friction", 0.0, 1.0, False)]
    truth = (0.3, 0.6)
    one = joint_design(evaluate, varies, [Target("poured", poured(truth), 0.002)], 3, budget=30)
    assert one["simulations"] == 30 and one["stopped_by"] == "budget"
    assert one["identified"] == [False, False] and one["ridge"]["on_a_ridge"]
    assert one["ridge"]["correlation"] < -0.8  # the ridge runs along x1 + x2 = const
    assert abs(abs(one["ridge"]["direction_u"][0]) - abs(one["ridge"]["direction_u"][1])) < 0.2
    two = joint_design(evaluate, varies, [Target("poured", poured(truth), 0.002),
                                          Target("hausner", ratio(truth), 0.004)], 3, budget=30)
    assert two["identified"] == [True, True] and not two["ridge"]["on_a_ridge"]
    for (lo, hi), t in zip(two["interval_95"], truth):
        assert lo <= t <= hi and hi - lo < 0.3


def test_bulk_of_two_parameters_writes_its_report_and_figure_and_resumes(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(SMALL_CASE)
    rng = np.random.default_rng(6)
    calls = []

    def evaluate(x):
        calls.append(x)
        return {"poured": 0.6 - 0.05 * (x[0] / 0.004 + x[1]) + rng.normal(0, 0.002, 3)}
    vary = ["material.surface_energy=0:0.004", "material.friction=0.1:0.9"]
    out = str(tmp_path / "b")
    rep = calibrate(str(case), vary, ["poured=0.55+-0.004"], budget=18, out_dir=out, evaluate=evaluate)
    assert len(calls) == 6 and all(len(x) == 2 for x in calls) and rep["simulations"] == 18
    stored = json.load(open(tmp_path / "b" / "report.json"))
    assert [v["key"] for v in stored["vary"]] == ["material.surface_energy", "material.friction"]
    assert len(stored["interval_95"]) == 2 and "ridge" in stored and (tmp_path / "b" / "report.png").is_file()
    again = calibrate(str(case), vary, ["poured=0.55+-0.004"], budget=24, out_dir=out, resume=True, evaluate=evaluate)
    assert len(calls) == 8 and again["simulations"] == 24  # the 6 stored points reused, 2 new ones run
