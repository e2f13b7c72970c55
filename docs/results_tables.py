"""Print the markdown tables of docs/results.md from the saved mini results (docs/mini_results).

    python docs/results_tables.py [study ...]        one run per member (the first mini results)
    python docs/results_tables.py --seeds [folder ...]  seeded results (folders with sweep_stats.json):
                                                        mean +- standard error over seeds, per seed, and
                                                        the verdicts on the paper's claims (CLAIMS below)
"""
from __future__ import annotations

import json
import math
import os
import sys

from jaxdem.analysis.packing_profile import profile_slope
from jaxdem.analysis.seed_statistics import claim_verdict, difference, mean_sem
from jaxdem.host.studies import STUDIES, load_study, project_root

SEEDED = os.path.join(project_root(), "docs", "mini_results")
STAT = "bed_packing_fraction_robust"  # comparisons use the robust bed measure (docs/physics.md)
# The paper's claims read from seeded folders: (folder or (A's folder, B's folder), claim, member A, member B,
# what the paper says[, statistic]); members are named by their varied values (run.seed left out), B is compared with A; the
# statistic is the robust bed phi unless a claim names another (SLOPE: the profile's slope in the bed).
SLOPE = "bed_profile_slope_per_mm"
CLAIMS = [
    ("4_2_1_stream_vs_at_once_seeds", "lower", {"insertion.kind": "stream"}, {"insertion.kind": "at_once"},
     "§4.2.1: at-once insertion gives a profile that declines with height, stream insertion a flat one "
     "(slope of the bed's profile [1/mm])", SLOPE),
    ("4_2_4_seeds_high", "same", {"force_model.model": "jkr"}, {"force_model.model": "jkr+vdw"},
     "§4.2.4: JKR only at the equivalent 0.0105 J/m² gives the bed of JKR + vdW at 0.004"),
    ("4_2_4_seeds_intermediate", "same", {"force_model.model": "jkr"}, {"force_model.model": "jkr+vdw"},
     "§4.2.4: JKR only at the equivalent 0.00105 J/m² gives the bed of JKR + vdW at 0.0004"),
    ("4_2_4_seeds_cohesionless", "same", {"force_model.model": "jkr"}, {"force_model.model": "jkr+vdw"},
     "§4.2.4: with no surface energy, JKR only (Hertz) and JKR + vdW (vdW alone) give the same bed"),
    ("4_1_1_at_once_dense_seeds", "lower", {"force_model.model": "jkr"}, {"force_model.model": "jkr+vdw"},
     "§4.1.1: from a dense start, JKR + vdW packs looser than JKR only (vdW closes the gaps in the fall)"),
    ("4_1_1_tall_column_seeds", "lower", {"force_model.model": "jkr"}, {"force_model.model": "jkr+vdw"},
     "§4.1.1 in a column 5 x taller (a 6 ms fall): JKR + vdW packs looser than JKR only"),
    ("4_1_2_at_once_sparse_seeds", "same", {"insertion.v_vf": 0.0, "force_model.model": "jkr"},
     {"insertion.v_vf": 0.0, "force_model.model": "jkr+vdw"},
     "§4.1.2: from a sparse start with no fluctuation the particles land one by one and the bed is dense "
     "with vdW as without"),
    ("4_1_2_at_once_sparse_seeds", "lower", {"insertion.v_vf": 0.0, "force_model.model": "jkr+vdw"},
     {"insertion.v_vf": 0.5, "force_model.model": "jkr+vdw"},
     "§4.1.2: a velocity fluctuation (v_vf 0 -> 0.5 m/s) makes them meet in flight and loosens the JKR + vdW bed"),
    ("4_1_2_at_once_sparse_seeds", "lower", {"insertion.v_vf": 0.0, "force_model.model": "jkr"},
     {"insertion.v_vf": 0.5, "force_model.model": "jkr"},
     "§4.1.2: ... and the JKR-only bed as well"),
    ("4_2_2_velocity_fluctuation_seeds", "lower", {"insertion.v_vf": 0.0}, {"insertion.v_vf": 1.25},
     "§4.2.2: a vertical velocity fluctuation (v_vf 0 -> 1.25 m/s) packs the bed looser"),
    ("4_2_2_velocity_fluctuation_seeds", "same", {"insertion.v_vf": 0.5}, {"insertion.v_vf": 1.25},
     "§4.2.2: above v_vf = 0.25 m/s the bed no longer loosens (plateau: 0.5 and 1.25 m/s alike)"),
    ("4_2_3_seeds", "lower", {"domain.lx": 1.8e-05}, {"domain.lx": 3.6e-05},
     "§4.2.3: a wider cross-section (N = 6 -> 12) packs the cohesive bed looser"),
    (("4_2_3_seeds", "4_2_3_wide_seeds"), "lower", {"domain.lx": 2.4e-05}, {"domain.lx": 6e-05},
     "§4.2.3: ... and from the base case N = 8 to the widest run here, N = 20"),
    ("4_2_3_wide_seeds", "lower", {"domain.lx": 4.8e-05}, {"domain.lx": 6e-05},
     "§4.2.3: ... and from N = 16 to N = 20"),
]

HEADER = ("| member | bed φ | bed Z | falling Z (n) | bed / falling particles | bed height [µm] | profile φ from the floor "
          "| run time [s] | p-steps/s |\n|---|---|---|---|---|---|---|---|---|")


def _f(v, fmt):
    return "nan" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def member_name(values):
    return ", ".join(f"{k.split('.')[-1]} = {v:.3g}" if isinstance(v, float) else f"{k.split('.')[-1]} = {v}"
                     for k, v in values.items())


def table(study):
    records = load_study(study)
    if not records:
        return f"({study}: no saved results)"
    rows = [HEADER]
    for r in records:
        s, a = r["summary"], r["analysis"] or {}
        k = s.get("ensemble_size", 1)
        rate = s.get("ensemble_particle_steps_per_s", s["particle_steps_per_s"])
        prof = a.get("profile_phi") or []
        rows.append(
            f"| {member_name(r['values'])} | {_f(s['bed_packing_fraction'], '.3f')} "
            f"| {_f(s['bed_mean_coordination'], '.2f')} "
            f"| {_f(a.get('falling_mean_coordination'), '.2f')} ({a.get('falling_count', 0)}) "
            f"| {s['bed_particles']} / {s['particles'] - s['bed_particles']} | {s['bed_height_m'] * 1e6:.1f} "
            f"| {', '.join(format(p, '.2f') for p in prof)} "
            f"| {s['wall_time_s']:.0f} (x{k}) | {rate:.3g} |")
    return "\n".join(rows)


def _load_seeded(folder):
    path = os.path.join(SEEDED, folder, "sweep_stats.json")
    if not os.path.isfile(path):
        return None, None
    stats = json.load(open(path))
    records = json.load(open(os.path.join(SEEDED, folder, "sweep.json")))
    return stats, records


def _pm(stats, key, fmt, scale=1.0):
    m, e = stats["mean"].get(key), stats["sem"].get(key)
    if m is None:
        return "nan"
    return f"{m * scale:{fmt}}" + ("" if e is None else f" ± {e * scale:{fmt}}")


def seeded_table(folder):
    """Each member's statistics over its seeds: mean ± standard error and the values per seed."""
    stats, records = _load_seeded(folder)
    if stats is None:
        return f"({folder}: no seeded results)"
    rows = ["| member | seeds | robust bed φ | per seed | paper's bed φ | robust height [µm] | bed Z |",
            "|---|---|---|---|---|---|---|"]
    for g in stats:
        per = [r["summary"][STAT] for r in records
               if {k: v for k, v in r["values"].items() if k != "run.seed"} == g["values"]]
        rows.append(f"| {member_name(g['values']) or 'all'} | {g['n']} | {_pm(g, STAT, '.3f')} "
                    f"| {', '.join(format(v, '.3f') for v in per)} | {_pm(g, 'bed_packing_fraction', '.3f')} "
                    f"| {_pm(g, 'bed_height_robust_m', '.1f', 1e6)} | {_pm(g, 'bed_mean_coordination', '.2f')} |")
    return "\n".join(rows)


def _member(stats, values):
    found = [g for g in stats if all(g["values"].get(k) == v for k, v in values.items())]
    return found[0] if len(found) == 1 else None


def _statistic(folder, stats, group, key):
    """(mean, standard error) of ``key`` over a member's seeds: from sweep_stats.json, or for the profile
    slope of results saved before it was a summary key, from each seed's analysis.json."""
    if key in group["mean"]:
        sem = group["sem"][key]
        return group["mean"][key], (sem if sem is not None else float("nan"))
    if key != SLOPE:
        return float("nan"), float("nan")
    _, records = _load_seeded(folder)
    values = []
    for r in records:
        if {k: v for k, v in r["values"].items() if k != "run.seed"} != group["values"]:
            continue
        a = json.load(open(os.path.join(SEEDED, folder, r["member"], "analysis.json")))
        values.append(1e-3 * profile_slope(a["profile_z_m"], a["profile_phi"], a["bed_height_robust_m"]))
    m, sem = mean_sem(values)
    return m, (sem if sem is not None else float("nan"))


def claims_table(sigmas=2.0):
    """Every claim of CLAIMS with the difference B - A of its statistic (the robust bed φ unless it names
    another), the combined standard error and the verdict (``seed_statistics.claim_verdict``)."""
    rows = ["| the paper's claim | B − A | combined s.e. | seeds | verdict |", "|---|---|---|---|---|"]
    for folder, claim, a_values, b_values, text, *stat in CLAIMS:
        key = stat[0] if stat else STAT
        folder_a, folder_b = (folder, folder) if isinstance(folder, str) else folder  # or (A's folder, B's)
        stats_a, _ = _load_seeded(folder_a)
        stats_b, _ = _load_seeded(folder_b)
        a = b = None
        if stats_a is not None and stats_b is not None:
            a, b = _member(stats_a, a_values), _member(stats_b, b_values)
        if a is None or b is None:
            rows.append(f"| {text} | – | – | – | not run with seeds yet |")
            continue
        (ma, sa), (mb, sb) = _statistic(folder_a, stats_a, a, key), _statistic(folder_b, stats_b, b, key)
        d, se = difference(ma, sa, mb, sb)
        shown = f"{d:+.3f} | {se:.3f}" if math.isfinite(d) and math.isfinite(se) else "n/a (a seed lacks it) | n/a"
        rows.append(f"| {text} | {shown} | {a['n']} + {b['n']} | **{claim_verdict(claim, d, se, sigmas)}** |")
    return "\n".join(rows)


if __name__ == "__main__":
    args = sys.argv[1:]
    if args and args[0] == "--seeds":
        folders = args[1:] or sorted(f for f in os.listdir(SEEDED) if os.path.isfile(os.path.join(SEEDED, f, "sweep_stats.json")))
        for folder in folders:
            print(f"### {folder}\n\n{seeded_table(folder)}\n")
        print(f"### The paper's claims (difference at 2 standard errors)\n\n{claims_table()}\n")
    else:
        for study in args or STUDIES:
            print(f"### {study}\n\n{table(study)}\n")
