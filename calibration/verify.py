"""Check an equivalent surface energy by real packing runs (paper §4.2.4).

The same case runs with JKR + vdW at its gamma and with JKR only at the
equivalent gamma from the pair-potential calibration, each over several
insertion seeds (a pour is chaotic: one run per model says little). Reported:
per model the mean and standard error over seeds of the robust bed packing
fraction, the coordination-number histograms (touching bounding spheres), their
differences, and a verdict from the difference of the means against the
combined standard error. The default case is the mini version of the paper's §4.2.4
highly cohesive pair: a stream of cubes with v_ad = v_vf = 0.5 m/s.
"""
from __future__ import annotations

import json
import os
from importlib import resources

import numpy as np

from calibration.equivalent import equivalent_surface_energy
from jaxdem.analysis.coordination import coordination_histogram
from jaxdem.analysis.seed_statistics import (
    INCONCLUSIVE,
    NOT_REPRODUCED,
    REPRODUCED,
    claim_verdict,
    difference,
    mean_sem,
)
from jaxdem.host.config import load_case, particle_radii, replace
from jaxdem.host.driver import run_batch
from jaxdem.host.estimates import check_resources
from jaxdem.host.initial_state import material_of
from jaxdem.host.report import report_run
from jaxdem.host.run_dir import prepare_run_dir, writing


def default_case_path():
    """The embedded laptop-scale case of `jaxdem-calibrate verify` (shipped with the package)."""
    return str(resources.files("calibration") / "cases" / "verify_default.toml")


def verify_case(case_path=None, out_dir="verify_output", seeds=3, sigmas=2.0, overrides=(), progress=False,
                force=False, jkr_surface_energy=None, figures=True):
    """Run both models over ``seeds`` insertion seeds and compare; returns the report (also report.json).

    jkr_surface_energy [J/m^2]: the JKR-only value to check (e.g. the dynamic equivalent of
    ``calibration.dynamic_equivalent``); default the static equivalent of the pair potentials.

    Each model's seeds run as one vmapped batch (``driver.run_batch``) into
    out_dir/<model>/seed=<k>/. Statistic: the robust bed packing fraction
    (``packing_profile.robust_bed``). Verdict: "equivalent" when the difference of the two
    means is within ``sigmas`` combined standard errors sqrt(se_a^2 + se_b^2), else "not
    equivalent"; with one seed there is no standard error and the verdict is "undecided".
    Runs already in out_dir are refused unless ``force`` (they are replaced). figures: each run's figures
    and run.xdmf (the post-run report's; False: none, ``jaxdem plot`` draws them later)."""
    if not (isinstance(seeds, int) and seeds >= 1):
        raise ValueError(f"seeds = {seeds!r} is not allowed: must be an integer >= 1")
    if not (isinstance(sigmas, (int, float)) and np.isfinite(sigmas) and sigmas > 0):
        raise ValueError(f"sigmas = {sigmas!r} is not allowed: a finite number > 0 (standard errors)")
    with writing(out_dir):  # one writer: a second verify into out_dir is refused
        return _verify(case_path, out_dir, seeds, sigmas, overrides, progress, force, jkr_surface_energy, figures)


def _verify(case_path, out_dir, seeds, sigmas, overrides, progress, force, jkr_surface_energy, figures):
    base = load_case(case_path or default_case_path(), list(overrides))
    gamma = base["material"]["surface_energy"]
    mat = material_of(base)
    r = particle_radii(base)[0]  # volume-equivalent radius (paper §2.2)
    g_static = float(equivalent_surface_energy(gamma, mat, r, "jkr+vdw", "jkr"))
    if jkr_surface_energy is not None and not (np.isfinite(jkr_surface_energy) and jkr_surface_energy >= 0):
        raise ValueError(f"jkr_surface_energy = {jkr_surface_energy!r} is not allowed: a finite value >= 0 J/m^2")
    g_eq = g_static if jkr_surface_energy is None else float(jkr_surface_energy)
    first = base["run"]["seed"]
    results = {}
    for label, model, g in (("jkr+vdw", "jkr+vdw", gamma), ("jkr", "jkr", g_eq)):
        cases, dirs = [], []
        for k in range(first, first + seeds):
            cases.append(replace(base, {"force_model.model": model, "material.surface_energy": g, "run.seed": k,
                                        "run.progress": bool(progress)}))
            dirs.append(os.path.join(out_dir, label.replace("+", "_"), f"seed={k}"))
        check_resources(cases)
        for d in dirs:
            prepare_run_dir(d, force=force)
        per_seed, zs = [], []
        for c, d, summ in zip(cases, dirs, run_batch(cases, dirs, progress=progress)):
            rep = report_run(d, c, summ, figures=figures)  # one bed per run: its summary and coordination numbers
            summ, bed = rep.summary, rep.bed
            z = bed["coordination"][bed["mask"]]  # touching bounding spheres
            zs.append(z)
            per_seed.append({"seed": c["run"]["seed"], "run_dir": d,
                             "bed_packing_fraction": summ["bed_packing_fraction_robust"],
                             "bed_packing_fraction_paper": summ["bed_packing_fraction"],
                             "mean_coordination": float(np.mean(z)) if len(z) else 0.0})
        mean, sem = mean_sem([p["bed_packing_fraction"] for p in per_seed])
        z_all = np.concatenate(zs) if zs else np.zeros(0, int)
        results[label] = {"surface_energy": g, "bed_packing_fraction_mean": mean, "bed_packing_fraction_sem": sem,
                          "mean_coordination": float(np.mean(z_all)) if len(z_all) else 0.0,
                          "coordination_histogram": coordination_histogram(z_all).tolist(), "seeds": per_seed}
    a, b = results["jkr+vdw"], results["jkr"]
    diff, se = difference(a["bed_packing_fraction_mean"], a["bed_packing_fraction_sem"], b["bed_packing_fraction_mean"],
                          b["bed_packing_fraction_sem"])
    verdict = {REPRODUCED: "equivalent", NOT_REPRODUCED: "not equivalent", INCONCLUSIVE: "undecided"}[
        claim_verdict("same", diff, se, sigmas)]
    report = {"gamma_jkr_vdw": gamma, "gamma_jkr_equivalent": g_eq, "ratio": g_eq / gamma if gamma else None,
              "gamma_jkr_static_equivalent": g_static,
              "gamma_jkr_source": "static equivalent" if jkr_surface_energy is None else "given",
              "statistic": "robust bed packing fraction (docs/physics.md), mean over seeds",
              "seeds": seeds, "runs": results, "packing_fraction_difference": diff,
              "combined_standard_error": se if np.isfinite(se) else None, "sigmas": sigmas,
              "coordination_histogram_difference": (np.array(b["coordination_histogram"])
                                                    - np.array(a["coordination_histogram"])).tolist(),
              "verdict": verdict}
    report = _finite_or_none(report)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(report, fh, indent=2, allow_nan=False)
    return report


def _finite_or_none(v):
    """The report with every NaN or infinite float replaced by None (standard JSON: null)."""
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite_or_none(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
