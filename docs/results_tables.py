"""Print the markdown tables of docs/results.md from the saved mini results (docs/mini_results).

    python docs/results_tables.py [study ...]
"""
from __future__ import annotations

import math
import sys

from jaxdem.host.studies import STUDIES, load_study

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


if __name__ == "__main__":
    for study in sys.argv[1:] or STUDIES:
        print(f"### {study}\n\n{table(study)}\n")
