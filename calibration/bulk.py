"""Calibrate a parameter from bulk measurements (poured and tapped packing, the Hausner ratio) by a sequential
design over seeded ensembles of runs, with a Gaussian-process response model and an interval.

A design point is the case at one value x of the varied parameter, run over ``seeds`` insertion seeds (one
vmapped batch): each observable's mean over the seeds and its standard error. For each measured target
(value y, standard deviation s), a Gaussian process (scikit-learn's ``GaussianProcessRegressor``: a
constant times a squared-exponential kernel in the scaled parameter u in [0, 1], each point's noise its
standard error squared) gives the predicted mean m(u) and its standard deviation sd(u). With a uniform
prior on u, the posterior of the parameter is

    p(u) ~ prod_targets N(y; m(u), sd(u)^2 + s^2)

on a grid of u; the estimate is its median and the 95 % interval its 2.5 and 97.5 % quantiles, so the
interval holds both the measurement's spread and the model's. The next point is where the posterior puts
mass and the model is unsure, the grid point maximising p(u) sum_t sd_t(u)^2 / (sd_t(u)^2 + s_t^2) at least
``MIN_SPACING`` from every point run (a point already run has a small sd there anyway); the design stops when the interval is narrower than ``width``
or the runs (points x seeds) reach ``budget``.

scikit-learn rather than a hand-written GP: a well-kept, widely used implementation of exactly this model
(heteroscedastic noise through ``alpha``, kernel hyper-parameters by marginal likelihood); tinygp and GPJax
would bring JAX-side GPs, which this design (a handful of points, fitted on the host) does not need.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

OBSERVABLES = {
    "poured": "packing fraction of the poured bed (the robust bed packing; with taps: before the first)",
    "tapped": "packing fraction after the taps ([tapping])",
    "hausner": "Hausner ratio: tapped / poured packing ([tapping])",
}
GRID = 401  # posterior grid points over the varied range
INITIAL_POINTS = (0.0, 0.5, 1.0)  # the first design, in the scaled parameter u
MIN_SPACING = 0.03  # a new point's least distance in u from the points run


@dataclasses.dataclass(frozen=True)
class Target:
    """A bulk measurement to match: name (poured, tapped or hausner), value and its standard deviation."""
    name: str
    value: float
    sd: float


@dataclasses.dataclass(frozen=True)
class Vary:
    """A calibrated parameter ``section.key`` over [lo, hi] (in its units), mapped to u in [0, 1] linearly or,
    with ``log``, in ln x."""
    key: str  # section.key
    lo: float
    hi: float
    log: bool  # scaled in ln x (a positive range spanning more than a factor 10)

    def x(self, u):
        """The parameter value at design coordinate u in [0, 1]."""
        u = np.asarray(u, np.float64)
        return np.exp(np.log(self.lo) + u * np.log(self.hi / self.lo)) if self.log else self.lo + u * (self.hi - self.lo)

    def u(self, x):
        """The design coordinate in [0, 1] of the parameter value x."""
        x = np.asarray(x, np.float64)
        return np.log(x / self.lo) / np.log(self.hi / self.lo) if self.log else (x - self.lo) / (self.hi - self.lo)


def parse_target(text) -> Target:
    """NAME=VALUE+-SD (e.g. hausner=1.25+-0.02); ValueError naming what is wrong."""
    name, _, rest = text.partition("=")
    value, sep, sd = rest.partition("+-")
    if name not in OBSERVABLES or not sep:
        raise ValueError(f"--target {text!r} is not allowed: use NAME=VALUE+-SD with NAME one of {sorted(OBSERVABLES)}")
    try:
        v, s = float(value), float(sd)
    except ValueError:
        raise ValueError(f"--target {text!r}: VALUE and SD must be numbers") from None
    if not (math.isfinite(v) and math.isfinite(s) and s > 0):
        raise ValueError(f"--target {text!r} is not allowed: a finite value and a standard deviation > 0")
    return Target(name, v, s)


def parse_vary(text) -> Vary:
    """section.key=LO:HI (e.g. material.surface_energy=0.0004:0.004); ValueError naming what is wrong."""
    key, _, rng = text.partition("=")
    lo, sep, hi = rng.partition(":")
    if "." not in key or not sep:
        raise ValueError(f"--vary {text!r} is not allowed: use section.key=LO:HI, e.g. material.surface_energy=0.0004:0.004")
    try:
        a, b = float(lo), float(hi)
    except ValueError:
        raise ValueError(f"--vary {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise ValueError(f"--vary {text!r} is not allowed: need finite LO < HI")
    return Vary(key, a, b, log=a > 0 and b / a > 10)


def fit_response(u, mean, se):
    """The Gaussian process of one observable over the design points (u, mean, standard error)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    u, mean, se = (np.asarray(v, np.float64) for v in (u, mean, se))
    scale = max(float(np.std(mean)), float(np.max(se)), 1e-12)
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(0.5, (0.05, 10.0))
    gp = GaussianProcessRegressor(kernel, alpha=(se / scale) ** 2 + 1e-10, normalize_y=False, n_restarts_optimizer=2,
                                  random_state=0)
    centre = float(np.mean(mean))
    gp.fit(u[:, None], (mean - centre) / scale)
    return gp, centre, scale


def predict(model, u):
    """The Gaussian process's (mean, standard deviation) of an observable at design coordinates u."""
    gp, centre, scale = model
    m, s = gp.predict(np.asarray(u, np.float64)[:, None], return_std=True)
    return centre + scale * m, scale * s


def posterior(points, targets, grid=None):
    """(grid u, posterior density p(u) normalised on the grid, {target: (mean, sd) on the grid})."""
    grid = np.linspace(0.0, 1.0, GRID) if grid is None else grid
    logp = np.zeros_like(grid)
    preds = {}
    for t in targets:
        model = fit_response([p["u"] for p in points], [p[t.name]["mean"] for p in points],
                             [p[t.name]["se"] for p in points])
        m, s = predict(model, grid)
        var = s**2 + t.sd**2
        logp += -0.5 * (t.value - m) ** 2 / var - 0.5 * np.log(var)
        preds[t.name] = (m, s)
    p = np.exp(logp - logp.max())
    return grid, p / np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(grid)), preds


def interval(grid, p, level=0.95):
    """(median, low, high) of the grid density p."""
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(grid))])
    cdf /= cdf[-1]
    q = lambda f: float(np.interp(f, cdf, grid))  # noqa: E731
    return q(0.5), q(0.5 * (1 - level)), q(0.5 * (1 + level))


def next_point(grid, p, preds, targets, points):
    """The u where the posterior has mass and the model is unsure (module docstring)."""
    gain = sum(preds[t.name][1] ** 2 / (preds[t.name][1] ** 2 + t.sd**2) for t in targets)
    score = p * gain
    for q in points:  # at least MIN_SPACING from every point run (two points a grid cell apart tell little more than one)
        score[np.abs(grid - q["u"]) < MIN_SPACING] = 0.0
    if not np.any(score > 0):  # every place with posterior mass is run already: the best of the rest
        score = p * gain * np.min([np.abs(grid - q["u"]) for q in points], axis=0)
    return float(grid[int(np.argmax(score))])


def grid_point(points):
    """The plain search's next point: the middle of the widest gap between the points run (a grid refined
    evenly: 0, 1/2, 1, then 1/4, 3/4, 1/8, ...), whatever the posterior says."""
    u = np.sort([q["u"] for q in points])
    k = int(np.argmax(np.diff(u)))
    return float(0.5 * (u[k] + u[k + 1]))


def design(evaluate, vary: Vary, targets, seeds, budget, width=0.0, points=None, on_point=None,
           strategy="sequential") -> dict:
    """The sequential design (module docstring). evaluate(x) -> {observable: [value per seed]}; points: design
    points already run (a resume); on_point(report) after every point once there are enough. strategy:
    "sequential" (the next point from the posterior) or "grid" (``grid_point``: the plain search it is
    compared with). Returns the report; ``stopped_by`` says why it stopped ("interval width" or "budget")."""
    if strategy not in ("sequential", "grid"):
        raise ValueError(f"strategy = {strategy!r} is not allowed: one of ['sequential', 'grid']")
    points = [_checked(q, targets) for q in points or []]
    if budget < len(INITIAL_POINTS) * seeds:
        raise ValueError(f"--budget {budget} is not allowed: the first design needs {len(INITIAL_POINTS)} points of "
                         f"{seeds} seeds ({len(INITIAL_POINTS) * seeds} runs)")
    todo = [u for u in INITIAL_POINTS if all(abs(u - q["u"]) > 1e-12 for q in points)]
    while True:
        if todo:
            u = todo.pop(0)
        else:
            grid, p, preds = posterior(points, targets)
            est, lo, hi = interval(grid, p)
            report = _report(vary, targets, seeds, points, grid, p, preds, est, lo, hi, budget, width)
            report["strategy"] = strategy
            narrow = bool(width) and vary.x(hi) - vary.x(lo) <= width
            if narrow or (len(points) + 1) * seeds > budget:
                report["stopped_by"] = "interval width" if narrow else "budget"
            if on_point:
                on_point(report)
            if "stopped_by" in report:
                return report
            u = next_point(grid, p, preds, targets, points) if strategy == "sequential" else grid_point(points)
        points.append(_checked(design_point(u, vary.x(u), evaluate(float(vary.x(u)))), targets))


GRID_2D = 81  # posterior grid points per parameter when two are varied
INITIAL_POINTS_2D = ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (0.5, 0.5))  # the first design in (u1, u2)
IDENTIFIED = 0.5  # a parameter is identified when its marginal 95 % interval is narrower than this share of its range
RIDGE = 3.0  # the posterior lies on a ridge when its 95 % extent along its major axis is this many times the minor's


def fit_response_nd(u, mean, se):
    """``fit_response`` over points u of shape (n, k): one length scale per parameter (an anisotropic RBF)."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    u, mean, se = np.asarray(u, np.float64), np.asarray(mean, np.float64), np.asarray(se, np.float64)
    scale = max(float(np.std(mean)), float(np.max(se)), 1e-12)
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF([0.5] * u.shape[1], (0.05, 10.0))
    gp = GaussianProcessRegressor(kernel, alpha=(se / scale) ** 2 + 1e-10, n_restarts_optimizer=2, random_state=0)
    centre = float(np.mean(mean))
    gp.fit(u, (mean - centre) / scale)
    return gp, centre, scale


def joint_posterior(points, targets, n=GRID_2D):
    """Two varied parameters: (grid (n*n, 2) of u, posterior density over the grid cells (sums to 1), {target:
    (mean, sd) on the grid}); the product over targets of N(y; m(u), sd(u)^2 + s^2) with a uniform prior."""
    g = np.linspace(0.0, 1.0, n)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    logp = np.zeros(len(grid))
    preds = {}
    for t in targets:
        gp, centre, scale = fit_response_nd([q["u"] for q in points], [q[t.name]["mean"] for q in points],
                                            [q[t.name]["se"] for q in points])
        m, sd = gp.predict(grid, return_std=True)
        m, sd = centre + scale * m, scale * sd
        var = sd**2 + t.sd**2
        logp += -0.5 * (t.value - m) ** 2 / var - 0.5 * np.log(var)
        preds[t.name] = (m, sd)
    p = np.exp(logp - logp.max())
    return grid, p / p.sum(), preds


def joint_summary(grid, p, varies, level=0.95):
    """What a two-parameter posterior says: each parameter's marginal median and 95 % interval (in its own
    units) and whether it is identified (interval narrower than IDENTIFIED of its range); the posterior's
    principal axes in the scaled parameters u (the ridge: its direction and its 95 % extents along and across,
    from the covariance: +-1.96 sd), and whether it lies on one (along / across > RIDGE)."""
    out = {"estimate": [], "interval_95": [], "identified": []}
    n = int(round(np.sqrt(len(grid))))
    for k, v in enumerate(varies):
        marginal = p.reshape(n, n).sum(axis=1 - k)
        cdf = np.cumsum(marginal)
        axis = np.linspace(0.0, 1.0, n)
        q = lambda f: float(np.interp(f, cdf, axis))  # noqa: E731
        lo, med, hi = q(0.5 * (1 - level)), q(0.5), q(0.5 * (1 + level))
        out["estimate"].append(float(v.x(med)))
        out["interval_95"].append([float(v.x(lo)), float(v.x(hi))])
        out["identified"].append(bool(hi - lo < IDENTIFIED))
    mean = p @ grid
    cov = (grid - mean).T @ ((grid - mean) * p[:, None])
    w, vecs = np.linalg.eigh(cov)
    along, across = 2 * 1.96 * np.sqrt(max(w[1], 0.0)), 2 * 1.96 * np.sqrt(max(w[0], 0.0))
    out["ridge"] = {"direction_u": vecs[:, 1].tolist(), "extent_95_along_u": float(along),
                    "extent_95_across_u": float(across), "on_a_ridge": bool(along > RIDGE * max(across, 1e-12)),
                    "correlation": float(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])) if cov[0, 0] * cov[1, 1] > 0
                    else 0.0}
    return out


def joint_next_point(grid, p, preds, targets, points):
    """``next_point`` over the two-parameter grid (at least MIN_SPACING in u from every point run)."""
    gain = sum(preds[t.name][1] ** 2 / (preds[t.name][1] ** 2 + t.sd**2) for t in targets)
    score = p * gain
    run = np.asarray([q["u"] for q in points])
    near = np.min(np.linalg.norm(grid[:, None, :] - run[None], axis=-1), axis=1)
    score = np.where(near < MIN_SPACING, 0.0, score)
    if not np.any(score > 0):
        score = p * gain * near
    return grid[int(np.argmax(score))].tolist()


def joint_grid_point(points, n=GRID_2D):
    """The plain search over two parameters: the grid point farthest from every point run (a space-filling
    design, whatever the posterior says)."""
    g = np.linspace(0.0, 1.0, n)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    run = np.asarray([q["u"] for q in points])
    return grid[int(np.argmax(np.min(np.linalg.norm(grid[:, None, :] - run[None], axis=-1), axis=1)))].tolist()


def joint_design(evaluate, varies, targets, seeds, budget, points=None, on_point=None, strategy="sequential") -> dict:
    """``design`` for two varied parameters: evaluate((x1, x2)) -> {observable: [value per seed]}; runs the
    first design (the corners and the centre), then a point at a time until the budget is spent; the report
    holds ``joint_summary`` (marginal intervals, the ridge) and the posterior on the grid."""
    if len(varies) != 2:
        raise ValueError(f"joint_design varies two parameters, not {len(varies)}")
    points = [_checked(q, targets) for q in points or []]
    if budget < len(INITIAL_POINTS_2D) * seeds:
        raise ValueError(f"--budget {budget} is not allowed: the first design needs {len(INITIAL_POINTS_2D)} points "
                         f"of {seeds} seeds ({len(INITIAL_POINTS_2D) * seeds} runs)")
    todo = [list(u) for u in INITIAL_POINTS_2D if all(np.linalg.norm(np.subtract(u, q["u"])) > 1e-12 for q in points)]
    while True:
        if todo:
            u = todo.pop(0)
        else:
            grid, p, preds = joint_posterior(points, targets)
            report = {"vary": [dataclasses.asdict(v) for v in varies], "targets": [dataclasses.asdict(t) for t in targets],
                      "seeds": seeds, "budget_runs": budget, "simulations": len(points) * seeds, "strategy": strategy,
                      "points": points, **joint_summary(grid, p, varies),
                      "model": {"kind": "scikit-learn GaussianProcessRegressor, ConstantKernel x anisotropic RBF in u, "
                                        "alpha = se^2", "grid_u": grid.tolist(), "posterior": p.tolist(),
                                "prediction": {k: {"mean": m.tolist(), "sd": sd.tolist()} for k, (m, sd) in preds.items()}}}
            if (len(points) + 1) * seeds > budget:
                report["stopped_by"] = "budget"
            if on_point:
                on_point(report)
            if "stopped_by" in report:
                return report
            u = joint_next_point(grid, p, preds, targets, points) if strategy == "sequential" else joint_grid_point(points)
        x = [float(v.x(c)) for v, c in zip(varies, u)]
        points.append(_checked(design_point(u, x, evaluate(tuple(x))), targets))


def design_point(u, x, values) -> dict:
    """A design point from its runs' values ({observable: [value per seed]}): each observable's mean over the
    seeds, its standard error (``seed_statistics.mean_sem``: nan for one seed) and the seeds' values."""
    from jaxdem.analysis.seed_statistics import mean_sem

    point = {"u": float(u), "x": float(x)} if np.ndim(u) == 0 else {"u": [float(c) for c in u],
                                                                     "x": [float(c) for c in x]}
    for name, vals in values.items():
        mean, se = mean_sem(vals)
        point[name] = {"mean": mean, "se": se, "seeds": [float(v) for v in vals]}
    return point


def _checked(point, targets):
    """The point with every target measured and given a standard error > 0 (one seed: a nominal 1e-3 of
    the mean)."""
    for t in targets:
        if t.name not in point:
            raise ValueError(f"--target {t.name}: the runs do not measure it ({OBSERVABLES[t.name]})")
        if not np.isfinite(point[t.name]["se"]) or point[t.name]["se"] <= 0:
            point[t.name]["se"] = max(1e-3 * abs(point[t.name]["mean"]), 1e-9)
    return point


def _report(vary, targets, seeds, points, grid, p, preds, est, lo, hi, budget, width):
    return {"vary": dataclasses.asdict(vary), "targets": [dataclasses.asdict(t) for t in targets], "seeds": seeds,
            "budget_runs": budget, "width": width, "simulations": len(points) * seeds,
            "points": sorted(points, key=lambda q: q["u"]),
            "estimate": float(vary.x(est)), "interval_95": [float(vary.x(lo)), float(vary.x(hi))],
            "model": {"kind": "scikit-learn GaussianProcessRegressor, ConstantKernel x RBF in u, alpha = se^2",
                      "grid_x": vary.x(grid).tolist(), "posterior": p.tolist(),
                      "prediction": {k: {"mean": m.tolist(), "sd": s.tolist()} for k, (m, s) in preds.items()}}}


def observables_of(analysis: dict, summary: dict) -> dict:
    """{observable: value} of one finished run (analysis.json, summary.json)."""
    out = {"poured": analysis.get("poured_bed_packing", summary.get("bed_packing_fraction_robust"))}
    if "tapped_bed_packing" in analysis:
        out.update(tapped=analysis["tapped_bed_packing"], hausner=analysis["hausner_ratio"])
    return out


def case_evaluator(base, vary, seeds, out_dir, progress=False):
    """evaluate(x): the case at vary.key = x over ``seeds`` seeds (one vmapped batch) into
    out_dir/points/<key>=<x>/seed=<k>/; a point already run there (its summaries written) is read back.
    vary: a Vary, or a list of two (then x is a pair and the folder names both)."""
    varies = vary if isinstance(vary, (list, tuple)) else [vary]
    from jaxdem.host.config import replace
    from jaxdem.host.driver import run_batch
    from jaxdem.host.report import report_run
    from jaxdem.host.run_dir import prepare_run_dir

    def evaluate(x):
        xs = list(x) if isinstance(x, (list, tuple)) else [x]
        first = base["run"]["seed"]
        values_of = {v.key: float(c) for v, c in zip(varies, xs)}
        cases = [replace(base, {**values_of, "run.seed": first + k, "run.progress": bool(progress)})
                 for k in range(seeds)]
        name = "__".join(f"{v.key}={c:.6g}" for v, c in zip(varies, xs))
        dirs = [os.path.join(out_dir, "points", name, f"seed={first + k}") for k in range(seeds)]
        for d in dirs:
            prepare_run_dir(d, force=True)
        values = {}
        for c, d, summ in zip(cases, dirs, run_batch(cases, dirs, progress=progress)):
            rep = report_run(d, c, summ)
            for k, v in observables_of(rep.analysis or {}, rep.summary).items():
                values.setdefault(k, []).append(v)
        return values
    return evaluate


def write_report(out_dir, report):
    """Write report.json (strict JSON) into out_dir, atomically; returns its path."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "report.json")
    with open(path + ".tmp", "w") as fh:
        json.dump(report, fh, indent=1, allow_nan=False)
    os.replace(path + ".tmp", path)
    return path


def draw_report(out_dir, report):
    """report.png: each target's response (design points with error bars, the model's mean and 95 % band), the
    target band, the estimate and its interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(report["vary"], list):
        return _draw_joint_report(out_dir, report, plt)
    targets = report["targets"]
    fig, axes = plt.subplots(1, len(targets), figsize=(5 * len(targets), 3.6), squeeze=False)
    x = np.asarray(report["model"]["grid_x"])
    for ax, t in zip(axes[0], targets):
        pred = report["model"]["prediction"][t["name"]]
        m, s = np.asarray(pred["mean"]), np.asarray(pred["sd"])
        ax.fill_between(x, m - 1.96 * s, m + 1.96 * s, alpha=0.25, label="model 95 %")
        ax.plot(x, m, label="model mean")
        px = [q["x"] for q in report["points"]]
        ax.errorbar(px, [q[t["name"]]["mean"] for q in report["points"]],
                    yerr=[1.96 * q[t["name"]]["se"] for q in report["points"]], fmt="o", label="design points")
        ax.axhspan(t["value"] - 1.96 * t["sd"], t["value"] + 1.96 * t["sd"], color="g", alpha=0.15, label="target")
        lo, hi = report["interval_95"]
        ax.axvspan(lo, hi, color="r", alpha=0.12, label="95 % interval")
        ax.axvline(report["estimate"], color="r")
        if report["vary"]["log"]:
            ax.set_xscale("log")
        else:  # small values (surface energies ~1e-3): one exponent for the axis, not crowded decimals
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-2, 3))
        ax.set_xlabel(report["vary"]["key"])
        ax.set_ylabel(t["name"])
        ax.legend(fontsize=7)
    fig.suptitle(f"estimate {report['estimate']:.4g}, 95 % [{report['interval_95'][0]:.4g}, "
                 f"{report['interval_95'][1]:.4g}] from {report['simulations']} runs", fontsize=9)
    return _saved(fig, plt, out_dir)


def calibrate(case_path, vary_texts, target_texts, seeds=3, budget=30, width=0.0, out_dir="bulk_output",
              resume=False, overrides=(), progress=False, evaluate=None, strategy="sequential"):
    """``jaxdem-calibrate bulk``: the design of ``design`` on a case, into out_dir (report.json, report.png, and
    points.json: every design point as soon as it has run, what --resume continues from). evaluate: the
    runs (default ``case_evaluator``; a stand-in response for tests)."""
    from jaxdem.host.config import load_case
    from jaxdem.host.run_dir import writing

    if len(vary_texts) not in (1, 2):
        raise ValueError(f"--vary given {len(vary_texts)} times: this design varies one or two parameters")
    varies = [parse_vary(t) for t in vary_texts]
    if len(varies) == 2 and varies[0].key == varies[1].key:
        raise ValueError(f"--vary {varies[0].key} is given twice: vary two different keys")
    vary = varies[0] if len(varies) == 1 else varies
    targets = [parse_target(t) for t in target_texts]
    if not targets:
        raise ValueError("--target is required: NAME=VALUE+-SD, NAME one of " + ", ".join(sorted(OBSERVABLES)))
    if not (isinstance(seeds, int) and seeds >= 2):
        raise ValueError(f"--seeds {seeds!r} is not allowed: at least 2 (a point's standard error needs them)")
    base = load_case(case_path, list(overrides))
    for v in varies:
        load_case(case_path, list(overrides) + [f"{v.key}={v.lo!r}"])  # the key and its range are case values
        load_case(case_path, list(overrides) + [f"{v.key}={v.hi!r}"])
    plan = {"case": os.path.abspath(case_path), "overrides": list(overrides),
            "vary": dataclasses.asdict(vary) if len(varies) == 1 else [dataclasses.asdict(v) for v in varies],
            "targets": [dataclasses.asdict(t) for t in targets], "seeds": seeds, "strategy": strategy}
    with writing(out_dir, must_exist=resume):
        points_path = os.path.join(out_dir, "points.json")
        points = []
        if resume:
            if not os.path.exists(points_path):
                raise ValueError(f"--resume: {points_path} does not exist (no design was started in {out_dir})")
            stored = json.load(open(points_path))
            differs = [k for k in plan if stored["plan"].get(k) != plan[k]]
            if differs:
                raise ValueError(f"--resume: the design in {out_dir} differs in {', '.join(differs)} "
                                 f"(stored {[stored['plan'].get(k) for k in differs]}); start a new one with another --out")
            points = stored["points"]
        elif os.path.exists(points_path):
            raise ValueError(f"{out_dir} holds a design already (points.json): --resume it or use another --out")
        run = evaluate or case_evaluator(base, vary, seeds, out_dir, progress)

        stored_points = list(points)

        def evaluated(x):
            values = run(x)
            u = float(vary.u(x)) if len(varies) == 1 else [float(v.u(c)) for v, c in zip(varies, x)]
            stored_points.append({"x": x if len(varies) == 1 else list(x), "u": u,
                                  **{k: {"seeds": [float(v) for v in vals]} for k, vals in values.items()}})
            with open(points_path + ".tmp", "w") as fh:
                json.dump({"plan": plan, "points": stored_points}, fh, indent=1, allow_nan=False)
            os.replace(points_path + ".tmp", points_path)
            return values

        if len(varies) == 1:
            report = design(evaluated, vary, targets, seeds, budget, width, points=_as_design_points(points),
                            on_point=lambda r: write_report(out_dir, r), strategy=strategy)
        else:
            if width:
                raise ValueError("--width is for one varied parameter: a design of two runs its --budget")
            report = joint_design(evaluated, varies, targets, seeds, budget, points=_as_design_points(points),
                                  on_point=lambda r: write_report(out_dir, r), strategy=strategy)
        report["plan"] = plan
        write_report(out_dir, report)
        draw_report(out_dir, report)
        return report


def _as_design_points(stored):
    """Design points from the stored seeds of points.json."""
    return [design_point(q["u"], q["x"], {k: v["seeds"] for k, v in q.items() if isinstance(v, dict) and "seeds" in v})
            for q in stored]


def _saved(fig, plt, out_dir):
    """The figure written as out_dir/report.png (and closed); its path."""
    fig.tight_layout()
    path = os.path.join(out_dir, "report.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _draw_joint_report(out_dir, report, plt):
    """report.png of two varied parameters: the posterior over both (the design points on it, the marginal
    95 % intervals as lines) and, per target, the model's mean over both with the target's value as a contour."""
    varies = [Vary(**v) for v in report["vary"]]
    grid = np.asarray(report["model"]["grid_u"])
    n = int(round(np.sqrt(len(grid))))
    x1 = varies[0].x(grid[:, 0]).reshape(n, n)
    x2 = varies[1].x(grid[:, 1]).reshape(n, n)
    panels = [("posterior", np.asarray(report["model"]["posterior"]).reshape(n, n), None)]
    panels += [(t["name"], np.asarray(report["model"]["prediction"][t["name"]]["mean"]).reshape(n, n), t["value"])
               for t in report["targets"]]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.8), squeeze=False)
    px = np.asarray([q["x"] for q in report["points"]])
    for ax, (name, z, level) in zip(axes[0], panels):
        im = ax.pcolormesh(x1, x2, z, shading="auto")
        fig.colorbar(im, ax=ax, label=name)
        if level is not None:
            ax.contour(x1, x2, z, levels=[level], colors="w")
        ax.plot(px[:, 0], px[:, 1], "r.", label="design points")
        for k, (lo, hi) in enumerate(report["interval_95"]):
            for b in (lo, hi):
                (ax.axvline if k == 0 else ax.axhline)(b, color="r", lw=0.8, ls="--")
        for k, v in enumerate(varies):
            if v.log:
                (ax.set_xscale if k == 0 else ax.set_yscale)("log")
            else:
                ax.ticklabel_format(axis="x" if k == 0 else "y", style="sci", scilimits=(-2, 3))
        ax.set_xlabel(varies[0].key)
        ax.set_ylabel(varies[1].key)
        ax.set_title(name, fontsize=9)
    ridge = report["ridge"]
    shown = "; ".join(f"{v.key} 95 % [{lo:.3g}, {hi:.3g}]" for v, (lo, hi) in zip(varies, report["interval_95"]))
    fig.suptitle(f"{report['simulations']} runs; {shown}; posterior extent along/across its axis "
                 f"{ridge['extent_95_along_u']:.2f}/{ridge['extent_95_across_u']:.2f} (scaled)", fontsize=8)
    return _saved(fig, plt, out_dir)
