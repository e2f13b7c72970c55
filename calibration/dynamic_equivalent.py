"""The dynamic equivalent surface energy: the JKR-only gamma whose pair collisions match JKR + vdW at gamma.

    python -m calibration.dynamic_equivalent --gamma 0.0004 --speeds 0.3 0.5 0.7 1.0 [--scan] [--json]

The paper's equivalent surface energy (Table 3, ``calibration.equivalent``) matches the depth of the
static pair potential. Here the match is of collisions instead: head-on impacts of two spheres of the
paper cube's volume-equivalent radius (``calibration.observables.pair_impact``: restitution = separation speed
over impact speed, 0 for a captured pair) at the given speeds, JKR + vdW at ``--gamma`` the target,
JKR only fitted by gradients through the runs (``calibration.fit.fit``). The speeds must be ones where
the target pair rebounds: where both models capture, restitution is 0 whatever gamma and says nothing.
``--scan`` also prints JKR only's restitution at gamma, at the static equivalent and around it.
Results: docs/results.md ("dynamic equivalent surface energy").
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

import jaxdem  # noqa: F401  (float64)
from calibration.equivalent import equivalent_surface_energy, material_with
from calibration.fit import Parameter, fit
from calibration.observables import PAPER_CUBE, pair_impact
from jaxdem.device.materials import Material, rayleigh_time
from jaxdem.device.shapes.superquadric import volume_equivalent_radius
from jaxdem.host.strict_json import strict_json




def dynamic_equivalent(gamma, speeds, steps=3000, material=None, radius=None, scan=False, dt_fraction=0.2,
                       shape="sphere", orientations=("face",), phases=1):
    """{target, fitted, standard_error, static_equivalent, ...} for JKR + vdW at ``gamma`` [J/m^2];
    dt_fraction: the impacts' time step as a fraction of the Rayleigh time (steps must grow as it falls);
    shape "cube": the paper's cubes at ``orientations`` (``calibration.observables.ORIENTATIONS``);
    phases: each impact averaged over that many gaps across one step."""
    material = material or Material()
    radius = radius or float(volume_equivalent_radius(*PAPER_CUBE))
    mat = material_with(material, surface_energy=gamma)
    if not 0.0 < dt_fraction <= 0.5:
        raise ValueError(f"dt_fraction = {dt_fraction} is not allowed: the time step must be in (0, 0.5] of the "
                         "Rayleigh time")
    dt = dt_fraction * rayleigh_time(radius, mat.density, mat.youngs_modulus, mat.poisson_ratio)
    chunk = 100 * max(1, round(0.2 / dt_fraction))
    kw = dict(radius=radius, steps=steps, chunk=chunk, dt=dt, shape=shape, orientations=tuple(orientations),
              phases=phases)
    target = np.asarray(pair_impact(mat, speeds, model="jkr+vdw", **kw)({}))
    if not np.any(target > 0.01):
        raise ValueError(f"JKR + vdW at gamma = {gamma} captures every pair at the speeds {list(speeds)}: "
                         "restitution 0 there says nothing about gamma; give speeds where it rebounds")
    observe = pair_impact(mat, speeds, model="jkr", **kw)
    static = float(equivalent_surface_energy(gamma, mat, radius))
    res = fit(observe, target, [Parameter("surface_energy", static, 0.0, 0.1)], max_iterations=40)
    out = {"gamma": gamma, "radius_m": radius, "speeds_m_s": list(speeds), "steps": steps, "dt_s": dt,
           "dt_fraction_of_rayleigh_time": dt_fraction, "shape": shape, "labels": observe.labels,
           "phases": phases,
           "target_restitution": target.tolist(), "static_equivalent": static, **res.as_json()}
    if scan:
        out["scan"] = {g: np.asarray(observe({"surface_energy": g})).tolist()
                       for g in sorted({gamma, static, 0.8 * static, 1.2 * static})}
    return out


def main(argv=None):
    """The command line of this study: the dynamic equivalent energy from pair impacts at the --speeds."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gamma", type=float, required=True, help="JKR + vdW surface energy [J/m^2]")
    ap.add_argument("--speeds", type=float, nargs="+", required=True, help="impact speeds [m/s]")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--dt-fraction", type=float, default=0.2,
                    help="time step as a fraction of the Rayleigh time (smaller: give proportionally more --steps)")
    ap.add_argument("--shape", default="sphere", choices=("sphere", "cube"),
                    help="sphere pairs of the cube's volume-equivalent radius, or the paper's cubes")
    ap.add_argument("--orientations", nargs="+", default=["face"], help="cube orientations (face edge corner tilted)")
    ap.add_argument("--phases", type=int, default=1, help="runs per impact with the gap shifted across a step")
    ap.add_argument("--scan", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = dynamic_equivalent(args.gamma, args.speeds, args.steps, scan=args.scan, dt_fraction=args.dt_fraction,
                             shape=args.shape, orientations=args.orientations, phases=args.phases)
    if args.json:
        print(json.dumps(strict_json(out), indent=1, allow_nan=False))
    else:
        g, se = out["fitted"]["surface_energy"], out["standard_error"]["surface_energy"]
        print(f"JKR + vdW gamma {args.gamma:g}: dynamic equivalent {g:.6g} +/- {se:.2g} J/m^2 "
              f"({g / args.gamma:.3f} x), static (Table 3 kind) {out['static_equivalent']:.6g} "
              f"({out['static_equivalent'] / args.gamma:.3f} x); speeds {args.speeds}, target e "
              f"{np.round(out['target_restitution'], 4).tolist()}, fitted e {np.round(out['observed'], 4).tolist()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
