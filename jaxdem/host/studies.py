"""The paper's studies (§4.1.1 to §4.2.4) as mini cases, their saved results, and tiny re-runs.

``cases/mini/<study>.toml`` holds each study's base case and its ``[sweep]``;
``cases/mini/run_all.sh`` runs them and copies the small results (sweep.json,
every member's summary.json and analysis.json, figures) to
``docs/mini_results/<study>/``. The notebooks read those with ``load_study``;
with ``tiny=True`` (the test suite) they re-run a study in seconds instead:
spheres of the cube's volume-equivalent radius, 40 particles, 0.06 ms, two members
that differ in v_vf only (one vmapped ensemble), all in one 24 x 24 x 90 um box: every study's
tiny run then has the same shapes and compiles the same step, which the persistent cache compiles
once for all of them.
"""
from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
import tomllib

from jaxdem.host.config import SHAPE_KEYS
from jaxdem.host.examples import examples_root, writable_root
from jaxdem.host.report import analyze_run
from jaxdem.host.strict_json import read_json
from jaxdem.host.sweep import run_sweep

STUDIES = ("4_1_1_at_once_dense", "4_1_2_at_once_sparse", "4_2_1_stream_vs_at_once", "4_2_2_velocity_fluctuation",
           "4_2_3_domain_size", "4_2_4_force_model_equivalence")
TINY_OVERRIDES = ('particles.shape="sphere"', "particles.count=40", "run.duration=6e-5", "run.chunk_steps=200",
                  "run.snapshots=2", "run.progress=false", "domain.lx=24e-6", "domain.ly=24e-6", "domain.lz=90e-6")
TINY_VARY = "insertion.v_vf=0,0.5"  # what a tiny re-run varies (the figures' code paths, not the study's keys)


def project_root():
    """Where the mini cases and saved results are (``examples.examples_root``: the checkout, a copy made by
    ``jaxdem examples DIR`` that the working directory is in, or an installed package's read-only copy)."""
    return examples_root()


def case_path(study):
    """The case file of a mini study by name (``ValueError`` naming the allowed studies otherwise)."""
    if study not in STUDIES:
        raise ValueError(f"study {study!r} is not known; allowed: {list(STUDIES)}")
    return os.path.join(project_root(), "cases", "mini", f"{study}.toml")


def load_study(study, root=None):
    """Saved records of a mini study: [{member, values, summary, analysis}], or None if not run yet."""
    root = root or os.path.join(project_root(), "docs", "mini_results")
    path = os.path.join(root, study, "sweep.json")
    if not os.path.exists(path):
        return None
    records = read_json(path)
    for r in records:
        a = os.path.join(root, study, r["member"], "analysis.json")
        r["analysis"] = read_json(a) if os.path.exists(a) else None
    return records


def seeded_records(folder, root=None):
    """Saved records of a seeded mini study (``docs/mini_results/<folder>/``, written by
    ``SEEDS=3 cases/mini/run_all.sh``), each with ``dir`` set to its member's saved folder so that
    ``jaxdem.host.sweep.draw_seed_profiles`` and ``draw_sweep`` can draw them; [] if not there."""
    root = root or os.path.join(project_root(), "docs", "mini_results")
    path = os.path.join(root, folder, "sweep.json")
    if not os.path.exists(path):
        print(f"{folder}: no seeded results saved in {root}")
        return []
    records = read_json(path)
    for r in records:
        r["dir"] = os.path.join(root, folder, r["member"])
    return records


def tiny_case_path(study):
    """A temporary copy of the study's case without its superquadric keys (a, b, c, n1, n2), which
    do not apply to the spheres of a tiny re-run; the remaining changes are ``TINY_OVERRIDES``."""

    text = open(case_path(study)).read()
    raw = tomllib.loads(text)
    drop = set(SHAPE_KEYS["superquadric"]) & set(raw.get("particles", {}))
    lines, section = [], None
    for line in text.splitlines():
        head = line.strip()
        if head.startswith("["):
            section = head.strip("[]").strip()
        elif section == "particles" and head.split("=", 1)[0].strip() in drop:
            continue
        lines.append(line)
    fd, path = tempfile.mkstemp(prefix=f"tiny_{study}_", suffix=".toml")
    with os.fdopen(fd, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def run_study(study, out_dir, tiny=False, vary=()):
    """Run a study's sweep into out_dir (tiny: the seconds-long stand-in); records as ``load_study``."""
    overrides = TINY_OVERRIDES if tiny else ()
    if tiny and not vary:  # two members that share shapes: one vmapped ensemble, one compile per study
        vary = [TINY_VARY]
    path = tiny_case_path(study) if tiny else case_path(study)
    try:
        records = run_sweep(path, list(vary), out_dir, overrides, progress=False, make_figures=not tiny)
    finally:
        if tiny:
            os.remove(path)
    for r in records:  # the post-run report wrote each member's analysis.json
        path = os.path.join(r["dir"], "analysis.json")
        r["analysis"] = read_json(path) if os.path.isfile(path) else analyze_run(r["dir"])
    return records


@functools.cache
def _tiny_runs_root():
    """The process's one temporary folder of tiny re-runs, removed when the process exits."""
    root = tempfile.mkdtemp(prefix="jaxdem_tiny_runs_")
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    return root


def tiny_runs_dir(study):
    """A new folder for a tiny re-run of ``study`` in the process's temporary folder of tiny runs, which is
    removed when the process exits (the records point into it while the process draws them)."""
    return tempfile.mkdtemp(prefix=f"{study}_", dir=_tiny_runs_root())


def study_records(study, tiny=False, out_dir=None, run_missing=False):
    """What a notebook draws: a tiny re-run (into ``out_dir``; None: ``tiny_runs_dir``, gone when the process
    exits), else the saved mini results, else (run_missing) a full mini run; [] when the study has not been run
    and run_missing is False."""
    if tiny:
        return run_study(study, out_dir or tiny_runs_dir(study), tiny=True)
    saved = load_study(study)
    if saved is not None:
        return saved
    if run_missing:
        return run_study(study, out_dir or os.path.join(writable_root(), "runs", f"mini_{study}"))
    print(f"{study}: no saved results yet; run `cases/mini/run_all.sh {study}` (or study_records(..., "
          "run_missing=True)) to make them")
    return []
