"""``jaxdem-calibrate``: equivalent surface energies, potential curves, sweeps, verification runs."""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys

import numpy as np

from jaxdem.host.cli import ShowDefaults
from jaxdem.host.strict_json import strict_json, write_json

# The commands import JAX, the engine and the observables inside the functions: `--help` and a bad argument
# are answered before the second or two those imports take.

PARAMS = ("youngs_modulus", "poisson_ratio", "d_min", "d_max", "radius")
ALIASES = {"E": "youngs_modulus", "nu": "poisson_ratio", "D_min": "d_min", "D_max": "d_max", "r": "radius"}


def _material(path):
    import jaxdem  # noqa: F401
    from jaxdem.host.config import validate
    from jaxdem.device.materials import Material
    if path is None:
        return Material(), 1.82e-6
    text = open(path).read()
    import tomllib
    raw = tomllib.loads(text)
    if "material" not in raw:
        raw = {"material": raw}
    minimal = {"run": {"duration": 1e-12, "snapshots": 0}, "particles": {"count": 1, "radius": raw.get("particles", {}).get(
        "radius", 1.82e-6)}, "domain": {"lx": 1.0, "ly": 1.0, "lz": 1.0}, "material": raw["material"]}
    case = validate(minimal)
    return Material(**case["material"]), case["particles"]["radius"]


def check_values(option, values, check, unit=""):
    """ConfigError naming ``option``, the value and what is allowed unless every value is finite and
    passes ``check`` (a case-file key's check from ``config.SCHEMA``: the calibration commands accept
    what a case file accepts)."""
    import math
    from jaxdem.host.config import ConfigError
    for v in values:
        msg = "must be a finite number" if not math.isfinite(v) else check(v)
        if msg:
            raise ConfigError(f"{option} {v!r} is not allowed: {msg}" + (f" [{unit}]" if unit else ""))


def _key_check(section, key):
    from jaxdem.host.config import SCHEMA
    spec = SCHEMA[section][key]
    return spec.check, spec.unit


def _material_and_radius(args):
    mat, r = _material(args.material)
    if getattr(args, "gamma", None) is not None:
        gammas = args.gamma if isinstance(args.gamma, list) else [args.gamma]
        check_values("--gamma", gammas, *_key_check("material", "surface_energy"))
    if args.superquadric is not None:
        from jaxdem.device.shapes.superquadric import volume_equivalent_radius
        for name, v in zip(("a", "b", "c", "n1", "n2"), args.superquadric):
            check_values(f"--superquadric {name} =", [v], *_key_check("particles", name))
        r = float(volume_equivalent_radius(*args.superquadric))
    elif args.radius is not None:
        check_values("--radius", [args.radius], *_key_check("particles", "radius"))
        r = args.radius
    return mat, r


def cmd_equivalent(args):
    """`jaxdem-calibrate equivalent`: the equivalent surface energies [J/m^2] of the --gamma values (or per
    pair of size classes of a case or run)."""
    from calibration.equivalent import equivalence_table, overlap_warnings
    if args.case or args.run:
        return _equivalent_over_sizes(args)
    if args.gamma is None:
        raise ValueError("--gamma is required (or --case / --run for a size distribution)")
    mat, r = _material_and_radius(args)
    rows = equivalence_table(args.gamma, mat, r, args.source, args.target)
    for w in overlap_warnings(rows, r):
        print(w, file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2, allow_nan=False))  # standard JSON: an undefined ratio is null
        return 0
    print(f"Equivalent surface energy: {args.source} -> {args.target}  (E = {mat.youngs_modulus:g} Pa, "
          f"nu = {mat.poisson_ratio:g}, r = {r:g} m, D_min = {mat.d_min:g} m, D_max = {mat.d_max:g} m)")
    head = (f"{'gamma ' + args.source + ' [J/m2]':>24} {'gamma ' + args.target + ' [J/m2]':>20} {'ratio':>8} "
            f"{'well depth [J]':>16} {'delta_eq src [m]':>17} {'delta_eq eqv [m]':>17}")
    print(head)
    for row in rows:
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.4f}"
        print(f"{row['gamma_source']:>24.6g} {row['gamma_equivalent']:>20.6g} {ratio:>8} "
              f"{row['well_depth_source_J']:>16.5g} {row['equilibrium_overlap_source_m']:>17.5g} "
              f"{row['equilibrium_overlap_equivalent_m']:>17.5g}")
    for note in dict.fromkeys(row["note"] for row in rows if row["note"]):
        print(f"-: {note}")
    return 0


def _equivalent_over_sizes(args):
    """``equivalent --case/--run``: the equivalent surface energy per pair of size classes."""
    import numpy as np

    from calibration.equivalent_sizes import equivalent_over_sizes
    from jaxdem.analysis.coordination import touching_pairs
    from jaxdem.host.config import load_case
    from jaxdem.host.initial_state import material_of, particle_sizes_of
    from jaxdem.host.io import load_run
    check_values("--classes", [args.classes], lambda v: None if v >= 1 else "must be >= 1")
    pairs = None
    if args.run:
        run = load_run(args.run)
        case = run.case
        if not run.snapshot_names:
            raise ValueError(f"--run {args.run}: its run.h5 holds no snapshot to count the bed's contacts in")
        snap = run.snapshot(len(run.snapshot_names) - 1)
        act = np.asarray(snap["active"], bool)
        sizes = 2.0 * np.asarray(snap["radius"])[act]
        pairs = touching_pairs(np.asarray(snap["position"])[act], np.asarray(snap["bounding_radius"])[act],
                               case["domain"]["lx"], case["domain"]["ly"],
                               tolerance=case["analysis"]["bed_contact_tolerance"])
        pairs = np.asarray(pairs).reshape(-1, 2)
    else:
        case = load_case(args.case)
        sizes = particle_sizes_of(case)
    if case.get("species"):
        raise ValueError(f"{args.case or args.run}: a case with [[species]] has several materials; the equivalent "
                         "energy across sizes takes one ([material]): run it on one species' case")
    mat = material_of(case)
    gammas = args.gamma if args.gamma is not None else [case["material"]["surface_energy"]]
    check_values("--gamma", gammas, *_key_check("material", "surface_energy"))
    reports = [equivalent_over_sizes(g, mat, sizes, args.classes, pairs=pairs, source=args.source, target=args.target)
               for g in gammas]
    if args.json:
        print(json.dumps(reports, indent=2, allow_nan=False))
        return 0
    for rep in reports:
        print(f"Equivalent surface energy across sizes: {rep['source']} at gamma = {rep['gamma_source']:g} J/m^2 -> "
              f"{rep['target']}; {len(sizes)} particles in {len(rep['class_counts'])} classes, weighted by "
              f"{rep['weighted_by']}")
        print(f"{'d_a [m]':>10} {'d_b [m]':>10} {'R* [m]':>10} {'weight':>8} {'gamma_eq [J/m2]':>16} {'ratio':>7}")
        for row in rep["pairs"]:
            print(f"{row['d_a_m']:>10.4g} {row['d_b_m']:>10.4g} {row['r_star_m']:>10.4g} {row['weight']:>8.4f} "
                  f"{row['gamma_equivalent']:>16.6g} {row['ratio']:>7.4f}")
        lo, hi = rep["gamma_equivalent_range"]
        print(f"chosen (contact-weighted geometric mean): gamma_eq = {rep['gamma_equivalent_chosen']:.6g} J/m^2 "
              f"(ratio {rep['ratio_chosen']:.4f}); spread: sd of ln gamma_eq {rep['ln_gamma_weighted_sd']:.4f}, "
              f"classes {lo:.6g} .. {hi:.6g} J/m^2")
    return 0


def cmd_curves(args):
    """`jaxdem-calibrate curves`: the pair-potential energy [J] against the overlap [m] of both models."""
    import jax.numpy as jnp
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from calibration.equivalent import equivalent_surface_energy
    from calibration.pair_potential import pair_system, potential_energy
    mat, r = _material_and_radius(args)
    os.makedirs(args.out, exist_ok=True)
    paths = []
    for g in args.gamma:
        ge = float(equivalent_surface_energy(g, mat, r, args.source, args.target))
        s_src, s_eq = pair_system(mat, r, gamma=g), pair_system(mat, r, gamma=ge)
        d = jnp.linspace(-args.min_gap, args.max_overlap, 2001)
        u_src = np.asarray(potential_energy(args.source, d, s_src))
        u_eq = np.asarray(potential_energy(args.target, d, s_eq))
        stem = os.path.join(args.out, f"potential_gamma_{g:g}")
        with open(stem + ".csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["overlap_m", f"U_{args.source}_gamma_{g:g}_J", f"U_{args.target}_gamma_{ge:.6g}_J"])
            w.writerows(zip(np.asarray(d), u_src, u_eq))
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(np.asarray(d) * 1e9, u_src, label=f"{args.source}, gamma = {g:g} J/m2")
        ax.plot(np.asarray(d) * 1e9, u_eq, "--", label=f"{args.target}, gamma = {ge:.4g} J/m2")
        ax.set_xlabel("overlap [nm]")
        ax.set_ylabel("total potential energy U [J]")
        ax.axhline(0, color="k", lw=0.5)
        ax.legend()
        fig.tight_layout()
        fig.savefig(stem + ".png", dpi=120)
        plt.close(fig)
        paths += [stem + ".png", stem + ".csv"]
    for p in paths:
        print(p)
    return 0


def ratio_and_sensitivity(param, values, gamma, material, radius, source="jkr+vdw", target="jkr"):
    """(ratio gamma'/gamma, d ratio / d param) for each value of ``param`` (autodiff)."""
    import jax
    import jax.numpy as jnp

    from calibration.equivalent import equivalent_surface_energy
    from jaxdem.device._pytree import replace
    from jaxdem.device.compiler import jit

    def ratio(v):
        mat, r = material, radius
        if param == "radius":
            r = v
        else:
            mat = replace(material, **{param: v})
        return equivalent_surface_energy(gamma, mat, r, source, target, check=False) / gamma

    vals = jnp.asarray(values, dtype=jnp.float64)
    f = jit(jax.vmap(jax.value_and_grad(ratio)))
    rat, sens = f(vals)
    return np.asarray(rat), np.asarray(sens)


def cmd_sweep(args):
    """`jaxdem-calibrate sweep`: the equivalent-energy ratio and its sensitivity against one material parameter."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    param = ALIASES.get(args.param, args.param)
    if param not in PARAMS:
        print(f"error: --param {args.param!r} is not allowed: one of {list(PARAMS)} (or {list(ALIASES)})",
              file=sys.stderr)
        return 2
    mat, r = _material_and_radius(args)
    check_values(f"--values (of {param})", args.values,
                 *_key_check("particles" if param == "radius" else "material", param))
    rat, sens = ratio_and_sensitivity(param, args.values, args.gamma, mat, r, args.source, args.target)
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, f"sweep_{param}")
    with open(stem + ".csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([param, "ratio", f"d_ratio_d_{param}", "elasticity_dlnratio_dlnparam"])
        for v, a, b in zip(args.values, rat, sens):
            w.writerow([v, a, b, b * v / a])
    fig, ax = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
    ax[0].semilogx(args.values, rat, "o-")
    ax[0].set_ylabel(f"gamma_{args.target} / gamma_{args.source}")
    ax[1].semilogx(args.values, sens * np.asarray(args.values) / rat, "o-")
    ax[1].set_ylabel("d ln ratio / d ln " + param)
    ax[1].set_xlabel(param)
    fig.tight_layout()
    fig.savefig(stem + ".png", dpi=120)
    plt.close(fig)
    for v, a, b in zip(args.values, rat, sens):
        print(f"{param} = {v:<12g} ratio = {a:.5f}   d ratio/d {param} = {b:.5g}")
    print(stem + ".png")
    print(stem + ".csv")
    return 0


def cmd_bulk(args):
    """`jaxdem-calibrate bulk`: one or two parameters from poured and tapped packing and the Hausner ratio."""
    from calibration.bulk import calibrate
    rep = calibrate(args.case, args.vary, args.target, seeds=args.seeds, budget=args.budget, width=args.width,
                    out_dir=args.out, resume=args.resume, overrides=args.set, strategy=args.strategy)
    if isinstance(rep["vary"], list):  # two parameters: each one's marginal interval, and the ridge
        for v, est, (lo, hi), ok in zip(rep["vary"], rep["estimate"], rep["interval_95"], rep["identified"]):
            print(f"{v['key']} = {est:.6g}, 95 % interval [{lo:.6g}, {hi:.6g}] ({'identified' if ok else 'not identified'})")
        r = rep["ridge"]
        print(f"posterior {'on a ridge' if r['on_a_ridge'] else 'not on a ridge'}: 95 % extent {r['extent_95_along_u']:.3g} "
              f"along {[round(c, 3) for c in r['direction_u']]} and {r['extent_95_across_u']:.3g} across (scaled "
              f"parameters), correlation {r['correlation']:+.2f}; {rep['simulations']} runs; "
              f"{os.path.join(args.out, 'report.json')}")
        return 0
    lo, hi = rep["interval_95"]
    print(f"{rep['vary']['key']} = {rep['estimate']:.6g}, 95 % interval [{lo:.6g}, {hi:.6g}] from {rep['simulations']} "
          f"runs ({len(rep['points'])} points x {rep['seeds']} seeds; stopped by {rep['stopped_by']}); "
          f"{os.path.join(args.out, 'report.json')}")
    return 0


def cmd_verify(args):
    """`jaxdem-calibrate verify`: a packing case run with both models at equivalent energies, compared over seeds."""
    from calibration.verify import verify_case
    check_values("--sigmas", [args.sigmas], lambda v: None if v > 0 else "must be > 0 (standard errors)")
    if args.jkr_surface_energy is not None:
        check_values("--jkr-surface-energy", [args.jkr_surface_energy], *_key_check("material", "surface_energy"))
    report = verify_case(args.case, args.out, seeds=args.seeds, sigmas=args.sigmas, overrides=args.set,
                         force=args.force, jkr_surface_energy=args.jkr_surface_energy, figures=not args.no_figures)
    print(json.dumps(report, indent=2, allow_nan=False))
    a, b = report["runs"]["jkr+vdw"], report["runs"]["jkr"]
    se = report["combined_standard_error"]
    print(f"bed packing fraction over {report['seeds']} seeds: JKR + vdW {a['bed_packing_fraction_mean']:.4f}, "
          f"JKR {b['bed_packing_fraction_mean']:.4f}; difference {report['packing_fraction_difference']:+.4f}, "
          f"combined standard error {'-' if se is None else f'{se:.4f}'} -> {report['verdict']}", file=sys.stderr)
    return 0 if report["verdict"] == "equivalent" else 1


def _observable(args, mat, r, model):
    """The fit's observable for these arguments, the material ``mat`` and the force model ``model``."""
    from calibration.observables import PAPER_CUBE, pair_impact, pressed_pair
    cube = tuple(args.superquadric) if args.superquadric is not None else PAPER_CUBE
    if args.observable in ("pair_impact", "pair-impact"):
        return pair_impact(mat, args.speeds, model=model, radius=r, steps=args.steps, shape=args.shape,
                           orientations=args.orientations, cube=cube, phases=args.phases)
    return pressed_pair(mat, args.overlaps, model=model, radius=r, shape=args.shape, orientation=args.orientations[0],
                        cube=cube, rate=args.rate)


def _assignments(items, option, material_only=True):
    """{'material.KEY' or 'force_model.model': value} from KEY=VALUE items (FitError names the bad one)."""
    from calibration.fit import FitError, material_key
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep:
            raise FitError(f"{option} {item!r} is not allowed: give KEY=VALUE with KEY a material field"
                           + ("" if material_only else " or force_model.model"))
        if not material_only and key.strip() == "force_model.model":
            from jaxdem.device.contact.force_model import ForceModel
            try:
                ForceModel(val.strip())
            except ValueError as exc:
                raise FitError(f"{option} {item!r} is not allowed: {exc}") from None
            out["force_model.model"] = val.strip()
            continue
        name = material_key(key, option)  # FitError for a key that is not a material field
        try:
            out[name] = float(val)
        except ValueError:
            raise FitError(f"{option} {item!r} is not allowed: the value must be a number") from None
    return out


def cmd_fit(args):
    """`jaxdem-calibrate fit`: material parameters fitted to pair impacts or a pressed pair by gradients."""
    import dataclasses
    import math
    from calibration.equivalent import material_with
    from calibration.fit import FitError, fit, parse_vary, read_restitution_csv
    mat, r = _material_and_radius(args)
    positive = lambda v: None if v > 0 else "must be > 0"  # noqa: E731
    check_values("--speeds", args.speeds, positive, "m/s")
    check_values("--overlaps", args.overlaps, positive, "m")
    check_values("--rate", [args.rate], positive, "m/s")
    check_values("--steps", [args.steps], positive)
    check_values("--phases", [args.phases], positive)
    # the targets first: a misspelt model or key is the error to name, before any start value
    truth = _assignments(args.target_from, "--target-from") if args.target_from else None
    ref = _assignments(args.target_model, "--target-model", material_only=False) if args.target_model else None
    parameters = [parse_vary(v, mat) for v in args.vary]
    given = [x for x in (args.target_csv, args.target_from, args.target_model) if x]
    if len(given) != 1:
        raise FitError("give the target as one of --target-csv FILE, --target-from KEY=VALUE ... or "
                       "--target-model force_model.model=MODEL KEY=VALUE ...")
    if args.observable == "pressed_pair" and args.target_csv:
        raise FitError("--target-csv is not allowed with --observable pressed_pair: a measured CSV holds restitution "
                       "(use --target-from or --target-model)")
    if args.target_csv:
        if args.shape != "sphere" and len(args.orientations) > 1:
            raise FitError(f"--target-csv with --orientations {' '.join(args.orientations)} is not allowed: a "
                           "restitution CSV has one value per speed; give one orientation")
        args.speeds, target = read_restitution_csv(args.target_csv)
    obs = _observable(args, mat, r, args.model)
    if args.target_from:
        # a synthetic check that starts at the truth finds nothing: without a given start, begin between
        # the truth and the upper bound (twice it when unbounded) and say so
        for k, (p, text) in enumerate(zip(parameters, args.vary)):
            if "=" not in text and p.name in truth and math.isclose(p.initial, truth[p.name], rel_tol=1e-12):
                start = 0.5 * (truth[p.name] + p.hi) if math.isfinite(p.hi) else 2.0 * truth[p.name] or 1.0
                parameters[k] = dataclasses.replace(p, initial=start)
                print(f"note: {p.name} starts at the target value {truth[p.name]:g}; fitting from {start:g} "
                      f"instead (give {p.name}=START to choose)", file=sys.stderr)
        target = np.asarray(obs(truth))  # (each observable is compiled as one program)
    if args.target_model:
        model = ref.pop("force_model.model", args.model)
        target = np.asarray(_observable(args, material_with(mat, **ref), r, model)({}))

    def progress(i, loss, values):
        if not args.json:
            print(f"iteration {i:3d}  loss {loss:.4e}  " + "  ".join(f"{k} = {v:.6g}" for k, v in values.items()),
                  file=sys.stderr, flush=True)
    res = fit(obs, target, parameters, max_iterations=args.max_iterations, progress=progress)
    out = res.as_json()
    out["observable"] = args.observable.replace("-", "_")
    out["labels"] = list(obs.labels)
    if args.observable == "pressed_pair":
        out["overlaps_m"] = list(map(float, obs.abscissa))
    else:
        out["impact_speeds_m_s"] = list(map(float, obs.abscissa))
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        write_json(os.path.join(args.out, "fit.json"), out, indent=2)
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(4.5, 3.5))
        x = np.asarray(obs.abscissa)
        groups = [slice(k * (len(x) // 2), (k + 1) * (len(x) // 2)) for k in range(2)] \
            if args.observable == "pressed_pair" else [slice(k * len(args.speeds), (k + 1) * len(args.speeds))
                                                      for k in range(len(x) // len(args.speeds))]
        for k, g in enumerate(groups):
            name = obs.labels[g.start].rsplit(" ", 2)[0]
            ax.plot(x[g], res.target[g], "o", color=f"C{k}", label=f"target {name}")
            ax.plot(x[g], res.observed[g], "-", color=f"C{k}", label=f"fitted {name}")
        if args.observable == "pressed_pair":
            ax.set_xlabel("overlap [m]")
            ax.set_ylabel("normal force [N]")
        else:
            ax.set_xscale("log")
            ax.set_xlabel("impact speed [m/s]")
            ax.set_ylabel("restitution [-]")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "fit.png"), dpi=120)
        plt.close(fig)
    if args.json:
        print(json.dumps(strict_json(out), indent=2, allow_nan=False))
    else:
        for k in res.parameters:
            print(f"{k} = {res.fitted[k]:.6g} +- {res.standard_error[k]:.2g}")
        print(f"loss {res.loss_initial:.3e} -> {res.loss_final:.3e} in {res.iterations} iterations")
    return 0


def parser():
    """The `jaxdem-calibrate` argument parser (every command and option; the CLI page of the docs is its help)."""
    ap = argparse.ArgumentParser(prog="jaxdem-calibrate",
                                 description="Equivalent JKR surface energy by pair-potential autodiff; fits of "
                                             "material parameters to pair impacts and to bulk measurements",
                                 formatter_class=ShowDefaults)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p):
        p.add_argument("--material", help="TOML with a [material] table (default: the paper's Table 1)")
        p.add_argument("--from", dest="source", default="jkr+vdw", choices=("jkr+vdw", "jkr"),
                       help="the model whose surface energies are given")
        p.add_argument("--to", dest="target", default="jkr", choices=("jkr+vdw", "jkr"),
                       help="the model whose equivalent energies are solved for")
        p.add_argument("--radius", type=float, default=None, help="volume-equivalent particle radius [m]")
        p.add_argument("--superquadric", type=float, nargs=5, metavar=("A", "B", "C", "N1", "N2"), default=None,
                       help="particle shape; its volume-equivalent radius is used (paper cube: 1.5e-6 x3, 8 8)")

    e = sub.add_parser("equivalent", formatter_class=ShowDefaults, help="equivalent surface energies (paper Table 3); with --case or --run, per "
                                          "pair of size classes of a size distribution")
    e.add_argument("--gamma", type=float, nargs="+", default=None,
                   help="surface energies of the --from model [J/m^2] (with --case/--run: default the case's)")
    e.add_argument("--json", action="store_true", help="print the table as JSON")
    e.add_argument("--case", default=None, help="a case with a size distribution: its material and the sizes it "
                                                "draws (its seed); the pair classes weighted as in a random bed")
    e.add_argument("--run", default=None, help="a run directory: its case, and its bed's touching pairs (last "
                                               "snapshot) as the pair classes' weights")
    e.add_argument("--classes", type=int, default=6, help="size classes (equal widths in ln d) for --case/--run")
    common(e)
    c = sub.add_parser("curves", formatter_class=ShowDefaults, help="potential-energy curves of both models (paper Fig. 5)")
    c.add_argument("--gamma", type=float, nargs="+", required=True, help="surface energies of the --from model [J/m^2]")
    c.add_argument("--out", required=True, help="directory for the curves (PNG and CSV)")
    c.add_argument("--min-gap", type=float, default=5e-9, help="most negative overlap plotted [m]")
    c.add_argument("--max-overlap", type=float, default=1.5e-7, help="largest overlap plotted [m]")
    common(c)
    s = sub.add_parser("sweep", formatter_class=ShowDefaults, help="how the ratio moves with a material parameter, with its sensitivity")
    s.add_argument("--param", required=True, help=f"one of {PARAMS} (aliases {list(ALIASES)})")
    s.add_argument("--values", type=float, nargs="+", required=True, help="the parameter's values (its SI unit)")
    s.add_argument("--gamma", type=float, default=0.004, help="surface energy of the --from model [J/m^2]")
    s.add_argument("--out", required=True, help="directory for the ratio's figure and CSV")
    common(s)
    v = sub.add_parser("verify", formatter_class=ShowDefaults, help="run a packing case with both models at equivalent energies and compare")
    v.add_argument("case", nargs="?", default=None, help="case file (default: the embedded laptop-scale case)")
    v.add_argument("--out", default="verify_output", help="directory for both models' runs and report.json")
    v.add_argument("--seeds", type=int, default=3, help="insertion seeds per model (one vmapped batch each)")
    v.add_argument("--sigmas", type=float, default=2.0,
                   help="equivalent when |difference of the means| <= sigmas x combined standard error")
    v.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="case overrides")
    v.add_argument("--force", action="store_true", help="replace the runs of an earlier verify in --out")
    v.add_argument("--no-figures", action="store_true", help="draw no figures of the runs (`jaxdem plot RUN_DIR` "
                   "draws them later)")
    v.add_argument("--jkr-surface-energy", type=float, default=None, metavar="GAMMA",
                   help="the JKR-only surface energy to check [J/m^2] (e.g. the dynamic equivalent); "
                        "default: the static equivalent of the pair potentials")
    f = sub.add_parser("fit", formatter_class=ShowDefaults, help="fit material parameters to pair impacts or a pressed pair by gradients "
                                   "through DEM runs")
    f.add_argument("--observable", default="pair_impact", choices=("pair_impact", "pressed_pair"),
                   type=lambda v: v.replace("-", "_"),  # pair-impact is read as pair_impact
                   help="what is matched: pair_impact, the restitution of head-on pairs at the --speeds; "
                        "pressed_pair, the normal force of a pair pressed to the --overlaps and pulled back")
    f.add_argument("--vary", nargs="+", required=True, metavar="KEY[=START[:LO:HI]]",
                   help="material fields to fit, as KEY or material.KEY (e.g. material.restitution "
                        "surface_energy=0.002)")
    f.add_argument("--target-from", nargs="+", default=None, metavar="KEY=VALUE",
                   help="synthetic target: the same model at these values (an identifiability check)")
    f.add_argument("--target-csv", default=None, help="measured restitution: columns impact_speed_m_s,restitution")
    f.add_argument("--target-model", nargs="+", default=None, metavar="KEY=VALUE",
                   help="reference model: force_model.model=MODEL and material.KEY=VALUE overrides (e.g. "
                        "force_model.model=jkr+vdw material.surface_energy=0.004)")
    f.add_argument("--shape", default="sphere", choices=("sphere", "cube"),
                   help="the bodies: spheres of --radius, or cubes (the paper's, or --superquadric)")
    f.add_argument("--orientations", nargs="+", default=["face"], choices=("face", "edge", "corner", "tilted"),
                   help="cube orientations (both bodies alike): face to face, edge to edge, corner to corner, or "
                        "faces turned 20 degrees about z (an oblique contact)")
    f.add_argument("--phases", type=int, default=1,
                   help="runs per impact with the initial gap shifted across one time step, averaged (smooths "
                        "the time-step staircase; costs that many runs)")
    f.add_argument("--overlaps", type=float, nargs="+", default=[2e-9, 5e-9, 1e-8, 2e-8],
                   help="pressed_pair: overlaps read on loading and unloading [m]")
    f.add_argument("--rate", type=float, default=0.01, help="pressed_pair: relative approach speed [m/s]")
    f.add_argument("--speeds", type=float, nargs="+", default=[0.05, 0.1, 0.3, 1.0], help="impact speeds [m/s]")
    f.add_argument("--model", default="jkr", help="force model of the simulated pairs (e.g. jkr, jkr+vdw, hertz)")
    f.add_argument("--steps", type=int, default=3000, help="steps per impact run (the slowest pair must separate)")
    f.add_argument("--max-iterations", type=int, default=50, help="L-BFGS iterations at most")
    f.add_argument("--out", default=None, help="directory for fit.json and fit.png")
    f.add_argument("--json", action="store_true", help="print parameters, fitted, standard_error, loss_initial, "
                   "loss_final, iterations as JSON")
    common(f)
    b = sub.add_parser("bulk", formatter_class=ShowDefaults, help="calibrate a parameter from bulk measurements (poured, tapped packing, Hausner "
                                    "ratio) by a sequential design over seeded runs of a case")
    b.add_argument("case", help="the case (with [tapping] for tapped and hausner targets)")
    b.add_argument("--vary", action="append", required=True, metavar="SECTION.KEY=LO:HI",
                   help="the parameter and its range, e.g. material.surface_energy=0.0004:0.004; give two to "
                        "calibrate two at once (each one's interval and the posterior's ridge; runs the --budget)")
    b.add_argument("--target", action="append", required=True, metavar="NAME=VALUE+-SD",
                   help="a measurement: poured, tapped (packing fractions) or hausner, with its standard deviation")
    b.add_argument("--seeds", type=int, default=3, help="insertion seeds per design point (one vmapped batch)")
    b.add_argument("--budget", type=int, default=30, help="the most runs (design points x seeds)")
    b.add_argument("--width", type=float, default=0.0, help="stop once the 95 %% interval is this narrow (units of "
                                                             "the parameter; 0: run the budget)")
    b.add_argument("--out", default="bulk_output", help="directory for points.json, report.json, report.png")
    b.add_argument("--resume", action="store_true", help="continue the design in --out")
    b.add_argument("--strategy", default="sequential", choices=("sequential", "grid"),
                   help="sequential: each next point where it narrows the interval most; grid: the plain search "
                        "(the widest gap halved), for comparison")
    b.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="case overrides")
    return ap


def main(argv=None):
    """Run `jaxdem-calibrate` with ``argv``; returns the exit status (0 ok, 2 bad input, 3 a run stopped)."""
    args = parser().parse_args(argv)
    from jaxdem.host.compilation import use_persistent_cache
    use_persistent_cache()  # before anything compiles (host/compilation.py: where, and how to turn it off)
    from calibration.equivalent import CalibrationError
    from jaxdem.device.engine import SimulationFailure
    from jaxdem.host.config import ConfigError
    from jaxdem.host.insertion import InsertionError
    try:
        return {"equivalent": cmd_equivalent, "curves": cmd_curves, "sweep": cmd_sweep, "verify": cmd_verify,
                "fit": cmd_fit, "bulk": cmd_bulk}[args.cmd](args)
    except (SimulationFailure, InsertionError) as exc:  # a run of the command stopped: say which, and where its
        print(f"error: {exc}", file=sys.stderr)  # last good state is (the message names the file)
        return 3
    except (CalibrationError, ConfigError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
