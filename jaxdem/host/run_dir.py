"""Run directories on the host: what a run leaves in one, refusing to mix two runs, clearing one cleanly.

A run directory holds one run: ``run.h5``, ``run.xdmf``, ``checkpoint.h5``,
``summary.json``, ``analysis.json`` and the figures (``RUN_FILES``); a sweep
directory holds ``sweep.json``, ``sweep_stats.json``, ``sweep.png`` and one run directory per member.
``prepare_run_dir`` is called before anything is written: a directory that
already holds a run is refused unless the command resumes it or was told to
replace it (``--force``), in which case the old run's files, and only those,
are removed first, so no summary, figure, xdmf or checkpoint of the old run is
left beside the new one.
"""
from __future__ import annotations

import json
import os

RUN_FILES = ("run.h5", "run.xdmf", "checkpoint.h5", "checkpoint.h5.tmp", "checkpoint_failure.h5",
             "checkpoint_failure.h5.tmp", "summary.json", "analysis.json", "profile.png", "coordination.png",
             "bed_height.png", "snapshot.png", "clusters.png", "timeseries.png", "paraview.png")
RUN_MARKERS = ("run.h5", "checkpoint.h5")  # a directory with one of these holds a run
SWEEP_FILES = ("sweep.json", "sweep_stats.json", "sweep.png", "sweep_profiles.png")


class RunDirectoryError(ValueError):
    """An output directory that cannot be used as asked (holds another run, is a file, cannot be made)."""


def _make(path):
    if os.path.exists(path) and not os.path.isdir(path):
        raise RunDirectoryError(f"--out {path!r} is an existing file, not a directory: give a directory path")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise RunDirectoryError(f"--out {path!r} cannot be created: {exc.strerror}") from None


def holds_run(path) -> list:
    """The run or sweep marker files in ``path`` (empty if it holds none)."""
    if not os.path.isdir(path):
        return []
    return [f for f in RUN_MARKERS + ("sweep.json",) if os.path.exists(os.path.join(path, f))]


def clear_run(path):
    """Remove the files a run writes in ``path`` (nothing else); return the names removed."""
    gone = []
    for name in RUN_FILES:
        f = os.path.join(path, name)
        if os.path.isfile(f):
            os.remove(f)
            gone.append(name)
    return gone


def clear_sweep(path):
    """Remove a sweep's own files and its members' run files (members listed in sweep.json)."""
    members = []
    index = os.path.join(path, "sweep.json")
    if os.path.isfile(index):
        try:
            members = [r["member"] for r in json.load(open(index))]
        except (OSError, ValueError, KeyError, TypeError):
            members = []
    for m in members:
        d = os.path.join(path, m)
        if os.path.isdir(d) and os.path.dirname(os.path.normpath(d)) == os.path.normpath(path):
            clear_run(d)
            if not os.listdir(d):
                os.rmdir(d)
    for name in SWEEP_FILES:
        f = os.path.join(path, name)
        if os.path.isfile(f):
            os.remove(f)
    clear_run(path)


def _refusal(path, found, what="a run"):
    return RunDirectoryError(
        f"--out {path!r} already holds {what} ({', '.join(found)}): continue it with --resume, replace it with "
        f"--force (removes the old files first), or choose another --out")


def prepare_run_dir(path, resume=False, force=False):
    """Make ``path`` ready for one run: refuse one that holds another run unless ``resume`` (it is
    continued) or ``force`` (its files are removed first). Errors: ``RunDirectoryError``."""
    if resume and force:
        raise RunDirectoryError("--resume and --force contradict each other: continue the run, or replace it")
    _make(path)
    found = holds_run(path)
    if resume:
        if "checkpoint.h5" not in found:
            raise RunDirectoryError(f"--resume: no checkpoint.h5 in {path!r} to continue from")
        return
    if found and not force:
        raise _refusal(path, found)
    if force:
        clear_sweep(path) if "sweep.json" in found else clear_run(path)


def prepare_sweep_dir(path, member_dirs, force=False, resume=False):
    """Make ``path`` ready for a sweep whose members write ``member_dirs``: refuse if it or a member
    directory holds a run, unless ``resume`` (the sweep continues: ``sweep.run_sweep``) or
    ``force`` (then the old sweep's and members' files are removed)."""
    if resume and force:
        raise RunDirectoryError("--resume and --force contradict each other: continue the sweep, or replace it")
    _make(path)
    found = holds_run(path)
    busy = [d for d in member_dirs if holds_run(d)]
    if resume:
        if not found and not busy:
            raise RunDirectoryError(f"--resume: {path!r} holds no sweep to continue")
    elif (found or busy) and not force:
        what = found + [os.path.relpath(d, path) + "/" for d in busy]
        raise _refusal(path, what, "a sweep" if "sweep.json" in found else "runs")
    if force:
        clear_sweep(path)
        for d in member_dirs:
            if os.path.isdir(d):
                clear_run(d)
    for d in member_dirs:
        _make(d)
