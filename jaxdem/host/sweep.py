"""Parameter sweeps (``jaxdem sweep``): one case, some keys varied, members batched where they can be.

``expand(case_path, vary, overrides)`` gives the product of the varied values
(``section.key=v1,v2,...``); ``run_sweep`` groups the members by
``ensemble.batch_key`` and runs each group as one vmapped ensemble (a group of
one, or ``batch=False``, runs alone), then writes each member's figures and
``sweep.json`` / ``sweep.png`` (bed packing fraction against the first varied key,
paper Figs 17b, 18b).
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os

import numpy as np

from jaxdem.host.config import ConfigError, check_resume, load_case, parse_override, replace, stored_case, to_toml
from jaxdem.host.driver import run_batch
from jaxdem.host.ensemble import batch_key
from jaxdem.host.estimates import check_resources
from jaxdem.host.io import RunFileError, checkpoint_info, read_json, write_json
from jaxdem.host.processes import ONE_PROCESS, barrier, share
from jaxdem.host.report import report_run
from jaxdem.host.run_dir import SWEEP_PLAN, clear_run, prepare_sweep_dir, writing


def parse_vary(text):
    """'section.key=v1,v2' -> ('section.key', [v1, v2]) with TOML-parsed values."""
    if "=" not in text:
        raise ConfigError(f"--vary {text!r} is not allowed: use section.key=v1,v2,... e.g. insertion.v_vf=0,0.25,0.5")
    name, values = text.split("=", 1)
    vals = [parse_override(f"{name}={v}")[2] for v in values.split(",") if v.strip()]
    for v in vals:
        if isinstance(v, float) and v != v:
            raise ConfigError(f"--vary {name.strip()} = nan is not allowed: must be a finite number")
    if not vals:
        raise ConfigError(f"--vary {text!r}: no values given")
    return name.strip(), vals


def member_name(assign):
    """A sweep member's directory name from its assignments, e.g. ``surface_energy=0.004__restitution=0.5``."""
    return "__".join(f"{k.split('.', 1)[1]}={v}" for k, v in assign)


SEED = "run.seed"


def expand(case_path, vary=(), overrides=(), zip_lists=None):
    """[(assignments [(key, value)], validated case)] for the product of the varied values
    (element by element with zip_lists). Without vary: the case's [sweep] vary and zip.
    ``[sweep] seeds = N`` > 1 runs every combination with run.seed = s, s + 1, ..., s + N - 1
    (s the case's seed): a product axis, also when the others are zipped. A value given twice
    (two members that would be one run) is refused."""
    return plan(case_path, vary, overrides, zip_lists)[1]


def plan(case_path, vary=(), overrides=(), zip_lists=None):
    """(the sweep's plan, ``expand``'s members): the plan is what ``sweep_plan.json`` stores and a
    ``--resume`` compares: the base case (TOML, after the overrides), the overrides, the varied keys
    and values, zip or product, the seeds and every member's name and values."""
    base = load_case(case_path, overrides)
    if not vary:  # the case's own sweep, zipped as it says
        vary = base["sweep"]["vary"]
        zip_lists = base["sweep"]["zip"] if zip_lists is None else zip_lists
    seeds = base["sweep"]["seeds"]
    if not vary and seeds == 1:
        raise ConfigError(f"{case_path}: nothing to sweep: give --vary section.key=v1,v2,..., [sweep] vary or "
                          "[sweep] seeds")
    zip_lists = bool(zip_lists)
    axes = [parse_vary(v) for v in vary]
    for name, vals in axes if not zip_lists else ():  # zipped lists may repeat a value: their pairs must differ
        twice = [v for k, v in enumerate(vals) if v in vals[:k]]
        if twice:
            raise ConfigError(f"--vary {name} = {twice[0]!r} is given twice: two members would be one run (and count "
                              "twice in the seed statistics); give each value once")
    if len({name for name, _ in axes}) < len(axes):
        raise ConfigError(f"--vary names a key twice ({[name for name, _ in axes]}): give each key once")
    if seeds > 1 and any(name == SEED for name, _ in axes):
        raise ConfigError(f"[sweep] seeds = {seeds} is not allowed together with a varied {SEED}: use one of them")
    if zip_lists and len({len(vals) for _, vals in axes}) > 1:
        raise ConfigError(f"[sweep] zip = true needs lists of one length, got {[len(v) for _, v in axes]} values")
    combos = list(zip(*[vals for _, vals in axes]) if zip_lists else itertools.product(*[vals for _, vals in axes]))
    names = [name for name, _ in axes]
    if seeds > 1:
        first = base["run"]["seed"]
        combos = [combo + (s,) for combo in combos for s in range(first, first + seeds)]
        names.append(SEED)
    out = []
    for combo in combos:
        assign = list(zip(names, combo))
        member = replace(base, {**dict(assign), "run.name": f"{base['run']['name']}__{member_name(assign)}"})
        out.append((assign, member))
    if len({member_name(a) for a, _ in out}) < len(out):
        names_ = [member_name(a) for a, _ in out]
        raise ConfigError(f"the sweep has the member {next(n for k, n in enumerate(names_) if n in names_[:k])!r} "
                          "twice (zipped lists repeat a pair of values): give each combination once")
    the_plan = {"base_case": to_toml(base), "overrides": list(overrides), "vary": list(vary), "zip": zip_lists,
                "seeds": seeds, "members": [{"member": member_name(a), "values": dict(a)} for a, _ in out]}
    return the_plan, out


def check_plan(out_dir, the_plan, members):
    """ConfigError unless a ``--resume`` of the sweep in ``out_dir`` continues the same sweep: the same
    members (names and values, zip or product, seeds), the same base case (a longer ``[run] duration``
    may continue it) and no run directory beside them of a member the plan does not have. Nothing in
    ``out_dir`` is changed. A sweep written before plans were stored is checked by its member
    directories and sweep.json only."""
    path = os.path.join(out_dir, SWEEP_PLAN)
    names = [m["member"] for m in the_plan["members"]]
    if os.path.isfile(path):
        try:
            with open(path) as fh:
                old = json.load(fh)
            old_members = {m["member"]: m["values"] for m in old["members"]}
            old_base = old["base_case"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"--resume: {path} is not a readable sweep plan ({exc}): start the sweep again with "
                              "--force") from None
        new_members = {m["member"]: m["values"] for m in the_plan["members"]}
        gone = [m for m in old_members if m not in new_members]
        added = [m for m in new_members if m not in old_members]
        if gone or added:
            raise ConfigError(f"--resume: the sweep in {out_dir!r} has other members: "
                              + "; ".join(x for x in (f"started without {added}" if added else "",
                                                      f"its {gone} are not in this one" if gone else "") if x)
                              + f" (it was started with --vary {old.get('vary')}, zip = {old.get('zip')}, seeds = "
                              f"{old.get('seeds')}, --set {old.get('overrides')}). Resume it with the same members, "
                              "or start another sweep with --force or another --out")
        check_resume(stored_case(old_base, source=path), stored_case(the_plan["base_case"], source="this sweep"),
                     f"{path} (the sweep's base case)")
        return
    recorded = []
    index = os.path.join(out_dir, "sweep.json")
    if os.path.isfile(index):
        try:
            recorded = [r["member"] for r in json.load(open(index))]
        except (OSError, ValueError, KeyError, TypeError):
            recorded = []
    others = sorted(set(recorded) - set(names)) + sorted(
        d for d in os.listdir(out_dir) if d not in names and d not in recorded
        and os.path.isfile(os.path.join(out_dir, d, "checkpoint.h5")))
    if others:
        raise ConfigError(f"--resume: {out_dir!r} holds members of another sweep ({others}), not members of this one: "
                          "resume it with its own --vary values, or start another sweep with --force or another --out")


def write_plan(out_dir, the_plan):
    """Write the sweep's plan (members and their assignments) as strict JSON, atomically; returns its path."""
    path = os.path.join(out_dir, SWEEP_PLAN)
    with open(path + ".tmp", "w") as fh:
        json.dump(the_plan, fh, indent=1, allow_nan=False)
    os.replace(path + ".tmp", path)
    return path


def _group_state(cases, dirs):
    """'done' (every member finished its duration: summary.json and a checkpoint at the last step),
    'started' (every member has a checkpoint: resume them), or 'new'."""
    ckpts = [os.path.join(d, "checkpoint.h5") for d in dirs]
    if not all(os.path.isfile(c) for c in ckpts):
        return "new"
    try:
        steps = [checkpoint_info(c)[0] for c in ckpts]
    except RunFileError:
        return "started"  # the resume names the damaged file
    finished = all(s >= cases[0].resolved.steps for s in steps) and all(
        os.path.isfile(os.path.join(d, "summary.json")) for d in dirs)
    return "done" if finished else "started"


def run_sweep(case_path, vary, out_dir, overrides=(), batch=True, progress=False, make_figures=True, zip_lists=None,
              force=False, resume=False, devices=None, processes=None):
    """Run the sweep into out_dir/<member>/; return the list of member records.

    Members that share shapes run as one batch (``driver.run_batch``, vmapped). A
    directory that already holds a sweep or member runs is refused unless ``force``
    (the old sweep's and members' files are removed first) or ``resume``: then
    finished batches are kept, started ones continue from their members'
    checkpoints bit for bit (a longer ``[run] duration`` is allowed), and batches
    never started run afresh. ``sweep.json`` is rewritten after every batch, so an
    interrupted sweep keeps the records of the batches it finished. devices: local devices a
    batch's members are spread over (None: all; ``driver.run_batch``). processes: this process's
    ``processes.ProcessGroup`` when several processes share the sweep (each runs its share of every
    batch; the leader prepares the directory and writes sweep.json once all have finished; the others
    return the records of their own members)."""
    processes = processes or ONE_PROCESS
    the_plan, members = plan(case_path, vary, overrides, zip_lists)
    hold = writing(out_dir, must_exist=resume) if processes.leader else contextlib.nullcontext()
    with hold:
        return _run_sweep(the_plan, members, out_dir, batch, progress, make_figures, force, resume, devices,
                          processes)


def _run_sweep(the_plan, members, out_dir, batch, progress, make_figures, force, resume, devices, processes):
    groups = {}
    for m in members:
        groups.setdefault(batch_key(m[1]) if batch else id(m), []).append(m)
    for whole in groups.values():
        check_resources([c for _, c in whole])
    if processes.leader:
        if resume:
            check_plan(out_dir, the_plan, members)
        prepare_sweep_dir(out_dir, [os.path.join(out_dir, member_name(a)) for a, _ in members], force=force,
                          resume=resume)
        write_plan(out_dir, the_plan)
    barrier("jaxdem sweep: directory prepared", processes)
    records = []
    for whole in groups.values():
        group = share(whole, processes)
        if not group:
            continue
        dirs = [os.path.join(out_dir, member_name(a)) for a, _ in group]
        cases = [c for _, c in group]
        state = _group_state(cases, dirs) if resume else "new"
        if state == "done":
            summaries = [read_json(os.path.join(d, "summary.json")) for d in dirs]
            summaries = [report_run(d, c, s).summary if make_figures and c["run"]["snapshots"]
                         and not os.path.isfile(os.path.join(d, "profile.png")) else s  # figures not drawn then
                         for d, c, s in zip(dirs, cases, summaries)]
        else:
            if state == "new":
                for d in dirs:
                    clear_run(d)
            summaries = run_batch(cases, dirs, resume=state == "started", progress=progress, devices=devices)
            summaries = [report_run(d, c, s, figures=make_figures).summary for d, c, s in zip(dirs, cases, summaries)]
        for (assign, _), d, s in zip(group, dirs, summaries):
            records.append(_record(assign, d, s, len(group)))
        if processes.count == 1:
            write_json(os.path.join(out_dir, "sweep.json"), records)
    if processes.count > 1:
        barrier("jaxdem sweep: every member finished", processes)
        if not processes.leader:
            return records
        records = [_record_on_disk(out_dir, assign) for assign, _ in members]
        write_json(os.path.join(out_dir, "sweep.json"), records)
    write_seed_statistics(records, out_dir)
    if make_figures:
        sweep_figure(records, out_dir)
        if any(SEED in r["values"] for r in records) and any(
                os.path.isfile(os.path.join(r["dir"], "analysis.json")) for r in records):
            seed_profiles_figure(records, out_dir)
    return records


def _record(assign, run_dir, summary, ensemble_size):
    """A member's record in sweep.json."""
    return {"member": member_name(assign), "dir": run_dir, "values": dict(assign), "ensemble_size": ensemble_size,
            "summary": summary}


def _record_on_disk(out_dir, assign):
    """A member's sweep record from its run directory (written by whichever process ran it)."""
    d = os.path.join(out_dir, member_name(assign))
    s = read_json(os.path.join(d, "summary.json"))
    return _record(assign, d, s, s.get("ensemble_size", 1))


def seed_profiles(records):
    """Per combination of the non-seed values: (slab centres [m], mean packing fraction per slab,
    its standard error over the seeds, n) from the members' analysis.json; slabs a seed's bed does
    not reach count as 0 there (no solid)."""
    groups = {}
    for r in records:
        key = tuple((k, v) for k, v in r["values"].items() if k != SEED)
        path = os.path.join(r["dir"], "analysis.json")
        if os.path.isfile(path):
            a = read_json(path)
            groups.setdefault(key, []).append((np.asarray(a["profile_z_m"], float), np.asarray(a["profile_phi"], float)))
    out = {}
    for key, profiles in groups.items():
        longest = max(profiles, key=lambda p: len(p[0]))[0]
        phi = np.zeros((len(profiles), len(longest)))
        for k, (_, f) in enumerate(profiles):
            phi[k, :len(f)] = f
        n = len(profiles)
        sem = np.std(phi, axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(len(longest))
        out[key] = (longest, phi.mean(axis=0), sem, n)
    return out


def draw_seed_profiles(records, ax):
    """Each combination's packing-fraction profile on ``ax``: mean over seeds with a band of +- one
    standard error (paper Figs 7, 10, 12, 14, 18a, 19)."""
    for key, (z, mean, sem, n) in seed_profiles(records).items():
        label = ", ".join(f"{k.split('.', 1)[1]}={v}" for k, v in key) or "all"
        line, = ax.plot(mean, z * 1e3, label=f"{label} (n = {n})")
        ax.fill_betweenx(z * 1e3, mean - sem, mean + sem, color=line.get_color(), alpha=0.25, lw=0)
    ax.set_xlabel("packing fraction [-] (mean over seeds +- s.e.)")
    ax.set_ylabel("height from the bottom [mm]")
    ax.set_xlim(0, 1)
    ax.legend(fontsize=7)


def seed_profiles_figure(records, out_dir):
    """sweep_profiles.png: ``draw_seed_profiles``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(4.5, 5))
    draw_seed_profiles(records, ax)
    return _save(fig, os.path.join(out_dir, "sweep_profiles.png"))


SEED_STATISTICS = ("bed_packing_fraction_robust", "bed_height_robust_m", "bed_packing_fraction", "bed_height_m",
                   "bed_profile_slope_per_mm",
                   "bed_mean_coordination", "contacts_per_particle", "bed_particles", "kinetic_energy_J")


def seed_statistics(records):
    """Members grouped by every varied value but run.seed: [{values, seeds, n, mean, std, sem}] with,
    per statistic of ``SEED_STATISTICS``, the mean over seeds, the sample standard deviation
    (n - 1) and the standard error std / sqrt(n) (None where n = 1 or a value is missing)."""
    groups = {}
    for r in records:
        key = tuple((k, v) for k, v in r["values"].items() if k != SEED)
        groups.setdefault(key, []).append(r)
    out = []
    for key, rs in groups.items():
        row = {"values": dict(key), "seeds": [r["values"].get(SEED) for r in rs], "n": len(rs), "mean": {},
               "std": {}, "sem": {}}
        for stat in SEED_STATISTICS:
            v = np.array([r["summary"].get(stat, np.nan) for r in rs], float)
            ok = np.all(np.isfinite(v))
            row["mean"][stat] = float(np.mean(v)) if ok else None
            sd = float(np.std(v, ddof=1)) if ok and len(v) > 1 else None
            row["std"][stat] = sd
            row["sem"][stat] = sd / float(np.sqrt(len(v))) if sd is not None else None
        out.append(row)
    return out


def write_seed_statistics(records, out_dir):
    """sweep_stats.json: ``seed_statistics`` of the records (standard JSON: missing values are null)."""
    path = os.path.join(out_dir, "sweep_stats.json")
    with open(path, "w") as fh:
        json.dump(seed_statistics(records), fh, indent=1, allow_nan=False)
    return path


def draw_sweep(records, ax):
    """Bed packing fraction against the first varied key other than the seed on ``ax``, one line per
    combination of the others: the robust measure (mean over seeds with its standard error as error
    bars when there are several) and the paper's measure dashed."""
    keys = [k for k in records[0]["values"] if k != SEED]
    rows = seed_statistics(records) if keys else [
        {"values": r["values"], "n": 1, "mean": {s: r["summary"].get(s, float("nan")) for s in SEED_STATISTICS},
         "sem": {s: None for s in SEED_STATISTICS}} for r in records]
    first = keys[0] if keys else SEED
    lines = {}
    for row in rows:
        rest = tuple((k, v) for k, v in row["values"].items() if k != first)
        m, e = row["mean"], row["sem"]
        lines.setdefault(rest, []).append((row["values"][first], _num(m["bed_packing_fraction_robust"]),
                                           _num(e["bed_packing_fraction_robust"], 0.0),
                                           _num(m["bed_packing_fraction"])))
    for rest, pts in lines.items():
        pts.sort(key=lambda p: (isinstance(p[0], str), p[0]))
        x = [p[0] for p in pts]
        label = ", ".join(f"{k.split('.', 1)[1]}={v}" for k, v in rest) or "robust"
        bars = ax.errorbar(x, [p[1] for p in pts], yerr=[p[2] for p in pts], marker="o", capsize=3, label=label)
        ax.plot(x, [p[3] for p in pts], "--", marker="x", color=bars[0].get_color(), lw=0.8)
    ax.plot([], [], "k--", marker="x", lw=0.8, label="paper's measure")
    n = max(row["n"] for row in rows)
    ax.set_xlabel(first)
    ax.set_ylabel("bed packing fraction [-]" + (f" (mean of {n} seeds, +- s.e.)" if n > 1 else ""))
    ax.legend(fontsize=7)


def sweep_figure(records, out_dir):
    """sweep.png: ``draw_sweep``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.5))
    draw_sweep(records, ax)
    return _save(fig, os.path.join(out_dir, "sweep.png"))


def _save(fig, path):
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _num(v, missing=float("nan")):
    return missing if v is None else v
