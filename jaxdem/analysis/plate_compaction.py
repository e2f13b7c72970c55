"""Uniaxial compaction by the lid (a case whose ``[lid]`` moves at a constant speed into the column): the
stress on the plate against the packing fraction of the bed between floor and lid.

From the run's time series (one row per chunk): the gap h = lid_z - floor_z [m], the plate stress
sigma = F_lid / (Lx Ly) [Pa] (F_lid: the particles' normal force on the lid, + pressing on it) and the
packing fraction phi = V_s / (Lx Ly h) of the particles' solid volume V_s [m^3] in the gap (every active
particle is below a pressing lid). Rows while the lid does not touch the bed (sigma = 0) are kept: the
curve starts at the bed's loose packing.
"""
from __future__ import annotations

import numpy as np


def lid_compacts(case) -> bool:
    """True when the case's lid moves down at a constant speed > 0 [m/s] (``[lid] motion = "velocity"``): a compaction run."""
    lid = case["lid"]
    return lid["motion"] == "velocity" and lid.get("speed", 0.0) > 0


def compaction_curve(case, timeseries, solid_volume) -> dict:
    """{"compaction_gap_m", "compaction_packing", "compaction_stress_pa"}: one entry per time-series row at
    and after the lid's start ({} unless the lid compacts)."""
    if not lid_compacts(case):
        return {}
    d = case["domain"]
    area = d["lx"] * d["ly"]
    t = np.asarray(timeseries["time"], np.float64)
    gap = np.asarray(timeseries["lid_z"], np.float64) - np.asarray(timeseries["floor_z"], np.float64)
    force = np.asarray(timeseries["lid_force"], np.float64)
    keep = (t >= case["lid"]["start"]) & np.isfinite(gap) & np.isfinite(force) & (gap > 0)
    return {"compaction_gap_m": gap[keep].tolist(),
            "compaction_packing": (solid_volume / (area * gap[keep])).tolist(),
            "compaction_stress_pa": (force[keep] / area).tolist()}
