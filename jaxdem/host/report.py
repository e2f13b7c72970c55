"""The one post-run report: a finished run's bed computed once, its outputs written once from it.

``report_run(run_dir, case, summary)`` reads the run (``io.load_run``), computes the bed of every
snapshot once (``analysis.run_analysis``; the final bed is the last snapshot's, which is the run's
final state, or the checkpoint's when the run keeps no snapshots), and writes, each once:
``analysis.json`` (the analysis), ``summary.json`` (the driver's summary with the final bed added),
the figures and ``run.xdmf``. ``jaxdem run``, ``jaxdem sweep`` (each member), ``jaxdem-calibrate
verify`` and ``jaxdem analyze`` / ``plot`` (which leave summary.json alone) all call it.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from jaxdem.analysis.plate_compaction import compaction_curve
from jaxdem.analysis.run_analysis import bed_summary, run_analysis, snapshot_bed
from jaxdem.host.io import RunFileError, load_run, read_checkpoint, write_json, write_summary, write_xdmf
from jaxdem.host.run_dir import RUN_FIGURES, clear_run

SNAPSHOT_FROM_STATE = ("position", "radius", "bounding_radius", "shape", "orientation", "active")


class Report(NamedTuple):
    """What ``report_run`` made: the summary (None when not asked for), the analysis (None without
    snapshots), the final bed (``analysis.run_analysis.snapshot_bed``) and the figure paths."""
    summary: dict | None
    analysis: dict | None
    bed: dict
    figures: list


def final_state_bed(run_dir, case):
    """``snapshot_bed`` of the run's final state (its checkpoint.h5): the bed of a run without snapshots."""
    state, _ = read_checkpoint(os.path.join(run_dir, "checkpoint.h5"))
    p = state.particles
    snap = {k: np.asarray(getattr(p, k)) for k in SNAPSHOT_FROM_STATE}
    return snapshot_bed(snap, case), int(state.step)


def report_run(run_dir, case=None, summary=None, figures=True, analysis=True) -> Report:
    """The post-run report of the run in ``run_dir`` (see the module docstring). case: the validated case
    (default: the one stored in run.h5); summary: the driver's summary, to which the final bed is added and
    which is written as summary.json (None: summary.json is left as it is); figures: draw the figures and
    run.xdmf (when the run has snapshots; after a run that draws none, those an earlier part of it drew
    before a resume are removed: they would show another state); analysis: write analysis.json (when it
    has snapshots)."""
    run = load_run(run_dir)
    case = run.case if case is None else case
    a = snap = bed = None
    if run.snapshot_names:
        a, snap, bed = run_analysis(case, (run.snapshot(k) for k in range(len(run.snapshot_names))))
    step = int(summary["steps"]) if summary is not None and "steps" in summary else None
    if bed is None or (step is not None and snap["step"] != step):  # no snapshot of the final state
        bed, _ = final_state_bed(run_dir, case)
    if a is not None:
        act = np.asarray(snap["active"], bool)
        solid = float(np.sum(4.0 / 3.0 * np.pi * np.asarray(snap["radius"])[act] ** 3))
        a.update(compaction_curve(case, run.timeseries, solid))
    paths = []
    if a is not None and analysis:
        write_json(os.path.join(run_dir, "analysis.json"), a)
    if a is not None and figures:
        from jaxdem.analysis.plots import draw_run_figures  # matplotlib: only where figures are drawn
        write_xdmf(run_dir)
        paths = draw_run_figures(run_dir, case, a, snap, bed, run.timeseries)
    elif summary is not None:
        clear_run(run_dir, RUN_FIGURES + ("run.xdmf",))
    if summary is not None:
        summary = {**summary, **bed_summary(bed)}
        if paths:
            summary["figures"] = paths
        write_summary(run_dir, summary)
    return Report(summary, a, bed, paths)


def analyze_run(run_dir, write=True) -> dict:
    """``jaxdem analyze``: the run's analysis (analysis.json written unless ``write`` is False)."""
    a = report_run(run_dir, figures=False, analysis=write).analysis
    if a is None:
        raise RunFileError(f"{os.path.join(run_dir, 'run.h5')} holds no snapshot (run.snapshots = 0?)")
    return a


def run_figures(run_dir) -> list:
    """``jaxdem plot``: analysis.json, the figures and run.xdmf of a run again; the figure paths."""
    rep = report_run(run_dir)
    if rep.analysis is None:
        raise RunFileError(f"{os.path.join(run_dir, 'run.h5')} holds no snapshot (run.snapshots = 0?)")
    return rep.figures
