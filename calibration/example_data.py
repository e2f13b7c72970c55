"""An example of "measured" impact data: restitution against impact speed simulated by jaxdem itself at
known parameters, with multiplicative Gaussian noise, written as a CSV that ``jaxdem-calibrate fit
--target-csv`` reads (columns ``fit.CSV_COLUMNS``). Fitting it back shows how well the parameters are
identified from data of that quality (docs/results.md, notebooks/05_gradient_calibration.ipynb).

    python -m calibration.example_data [--out calibration/cases/impact_example.csv]

Default: JKR only, the paper's material (Table 1) with surface energy 0.0004 J/m^2 and restitution 0.3,
spheres of the paper cube's volume-equivalent radius (1.823 um), eight speeds from 0.3 to 3 m/s (capture
is near 0.2 m/s: the low speeds carry the surface energy, the high ones the restitution), 3 % noise, seed 0.
"""
from __future__ import annotations

import argparse
import csv
import os

import numpy as np

from calibration.fit import CSV_COLUMNS
from calibration.observables import pair_impact
from jaxdem.device.materials import Material

TRUTH = {"surface_energy": 0.0004, "restitution": 0.3}
SPEEDS = (0.3, 0.4, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0)
RADIUS = 1.8227934894824392e-06  # volume-equivalent radius of the paper's cube [m]
DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "cases", "impact_example.csv")


def noisy_restitution(truth=TRUTH, speeds=SPEEDS, noise=0.03, seed=0, model="jkr", steps=3000, radius=RADIUS):
    """(speeds [m/s], exact restitution, noisy restitution = exact x (1 + noise N(0, 1)))."""
    speeds = np.asarray(speeds, float)
    exact = np.asarray(pair_impact(Material(), speeds, model=model, radius=radius, steps=steps)(dict(truth)))
    noisy = exact * (1.0 + noise * np.random.default_rng(seed).standard_normal(exact.shape))
    return speeds, exact, noisy


def write_csv(path, speeds, restitution):
    """Write impact speeds [m/s] and restitution coefficients as a CSV with CSV_COLUMNS; returns the path."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for v, e in zip(speeds, restitution):
            w.writerow([f"{v:.6g}", f"{e:.6f}"])
    return path


def main(argv=None):
    """The command line: write the example restitution CSV (--out, --noise, --seed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=DEFAULT_OUT)
    ap.add_argument("--noise", type=float, default=0.03, help="relative standard deviation of the noise")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    speeds, exact, noisy = noisy_restitution(noise=args.noise, seed=args.seed)
    write_csv(args.out, speeds, noisy)
    for v, e, n in zip(speeds, exact, noisy):
        print(f"{v:5.2f} m/s  exact {e:.4f}  noisy {n:.4f}")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
