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
    with pytest.raises(ValueError, match="this design varies one parameter"):
        calibrate(str(case), vary + ["material.friction=0.1:0.5"], target, out_dir=str(tmp_path / "two"))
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
