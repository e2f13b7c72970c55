"""Check an equivalent surface energy by real packing runs (paper §4.2.4).

The same case runs twice: JKR + vdW at its gamma, and JKR only at the
equivalent gamma from the pair-potential calibration. Reported: the bed packing
fractions (top and bottom 10 % excluded), the coordination-number histograms
(touching bounding spheres), their differences and a verdict against a tolerance
on the packing fraction. The default case is the mini version of the paper's §4.2.4
highly cohesive pair: a stream of cubes with v_ad = v_vf = 0.5 m/s.
"""
from __future__ import annotations

import os
from importlib import resources

import numpy as np

from calibration.equivalent import equivalent_surface_energy
from jaxdem.analysis.coordination import coordination_histogram
from jaxdem.analysis.run_report import snapshot_bed
from jaxdem.config import load_case, particle_radii
from jaxdem.io import load_run
from jaxdem.runner import material_of, run_case


def default_case_path():
    return str(resources.files("calibration") / "cases" / "verify_default.toml")


def bed_coordination(run_dir, case):
    """Coordination numbers (touching bounding spheres) of the bed particles and their histogram."""
    bed = snapshot_bed(load_run(run_dir).snapshot(-1), case)
    z = bed["coordination"][bed["mask"]]
    return z, coordination_histogram(z)


def verify_case(case_path=None, out_dir="verify_output", tolerance=0.05, overrides=(), progress=False, force=False):
    """Run both models and compare; returns the report dict (also written as report.json).

    Runs already in out_dir are refused unless ``force`` (they are replaced)."""
    base = load_case(case_path or default_case_path(), list(overrides))
    gamma = base["material"]["surface_energy"]
    mat = material_of(base)
    r = particle_radii(base)[0]  # volume-equivalent radius (paper §2.2)
    g_eq = float(equivalent_surface_energy(gamma, mat, r, "jkr+vdw", "jkr"))
    results = {}
    for label, model, g in (("jkr+vdw", "jkr+vdw", gamma), ("jkr", "jkr", g_eq)):
        case = load_case(case_path or default_case_path(), list(overrides) + [
            f"force_model.model=\"{model}\"", f"material.surface_energy={g!r}", f"run.progress={str(progress).lower()}"])
        d = os.path.join(out_dir, label.replace("+", "_"))
        summary = run_case(case, d, make_figures=False, force=force)
        z, hist = bed_coordination(d, case)
        results[label] = {"surface_energy": g, "bed_packing_fraction": summary["bed_packing_fraction"],
                          "mean_coordination": float(np.mean(z)) if len(z) else 0.0,
                          "coordination_histogram": hist.tolist(), "run_dir": d}
    a, b = results["jkr+vdw"], results["jkr"]
    diff = b["bed_packing_fraction"] - a["bed_packing_fraction"]
    report = {"gamma_jkr_vdw": gamma, "gamma_jkr_equivalent": g_eq, "ratio": g_eq / gamma if gamma else None,
              "runs": results, "packing_fraction_difference": diff,
              "coordination_histogram_difference": (np.array(b["coordination_histogram"])
                                                    - np.array(a["coordination_histogram"])).tolist(),
              "tolerance": tolerance,
              "verdict": "equivalent" if abs(diff) <= tolerance else "not equivalent"}
    os.makedirs(out_dir, exist_ok=True)
    import json
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(report, fh, indent=2)
    return report
