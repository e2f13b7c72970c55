"""Gradient-based calibration through short DEM runs: fit material parameters so that a simulated
observable (``calibration.observables``: pair impact, pressed pair, cluster compaction) matches
targets, with gradients through the runs and an optax optimiser.

Parameters are any numeric fields of ``Material`` (surface_energy, restitution, youngs_modulus,
poisson_ratio, friction, d_min, d_max, density). Each is optimised in an unbounded variable u:
x = lo + (hi - lo) sigmoid(u) when both bounds are finite, x = lo + exp(u) (lo > 0 or lo = 0) when
only the lower one is, so a bounded parameter never leaves its bounds. The loss is the mean squared
residual r_k = (y_sim_k - y_target_k) / s_y, with s_y the observable's ``scale`` (1 for a restitution,
a force scale for forces in newtons). optax's L-BFGS proposes each step, halved until the loss falls,
until the loss falls below ``loss_tolerance`` or changes by less than ``step_tolerance`` (relative)
between iterations. The
gradient is reverse mode through the checkpointed rollout, or forward mode (one tangent per parameter)
where the observable says ``differentiation = "forward"`` (superquadric contacts). Standard errors at
the optimum come from the Gauss-Newton Hessian: Cov = s^2 (J^T J)^-1 with J = dr/dx and
s^2 = sum r^2 / (n - p).
"""
from __future__ import annotations

import csv
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax

from calibration.observables import ObservableError
from jaxdem.device.compiler import jit
from jaxdem.device.materials import Material

FITTABLE = tuple(f.name for f in dataclasses.fields(Material))


class FitError(ObservableError):
    """Bad fit input: names the key, the value and what is allowed."""


@dataclasses.dataclass(frozen=True)
class Parameter:
    """A parameter to fit: its Material field, starting value and bounds (hi may be inf)."""

    name: str
    initial: float
    lo: float = 0.0
    hi: float = math.inf

    def __post_init__(self):
        if self.name not in FITTABLE:
            raise FitError(f"--vary {self.name!r} is not allowed: fit one of {', '.join(FITTABLE)}")
        if not (self.lo < self.hi) or not math.isfinite(self.lo):
            raise FitError(f"bounds of {self.name} [{self.lo}, {self.hi}] are not allowed: need a finite lo < hi")
        if not self.lo < self.initial < self.hi:
            raise FitError(f"{self.name} = {self.initial} is not allowed: the start must lie strictly inside "
                           f"({self.lo}, {self.hi})")

    def to_unbounded(self, x):
        """x in (lo, hi) to the real line (logit of the scaled value; log(x - lo) without an upper bound)."""
        if math.isfinite(self.hi):
            t = (x - self.lo) / (self.hi - self.lo)
            return jnp.log(t) - jnp.log1p(-t)
        return jnp.log(x - self.lo)

    def from_unbounded(self, u):
        """The inverse of ``to_unbounded``: a real u back to (lo, hi)."""
        if math.isfinite(self.hi):
            return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(u)
        return self.lo + jnp.exp(u)


@dataclasses.dataclass
class FitResult:
    """The fit: parameters, fitted values and their standard errors (from the Gauss-Newton Hessian), the
    loss before and after, iterations, the loss history, and the observed and target curves."""
    parameters: list
    fitted: dict
    standard_error: dict
    loss_initial: float
    loss_final: float
    iterations: int
    loss_history: list
    observed: np.ndarray
    target: np.ndarray

    def as_json(self):
        """The result as plain JSON-ready Python (arrays as lists)."""
        return {"parameters": self.parameters, "fitted": self.fitted, "standard_error": self.standard_error,
                "loss_initial": self.loss_initial, "loss_final": self.loss_final, "iterations": self.iterations,
                "loss_history": self.loss_history, "observed": self.observed.tolist(), "target": self.target.tolist()}


def fit(observe, target, parameters, max_iterations=50, loss_tolerance=1e-12, step_tolerance=1e-10,
        progress=None, se_step=1e-2):
    """Fit ``parameters`` (a list of Parameter) so that ``observe(values)`` matches ``target``.

    Two compiled programs: the residuals (the observable's own program where it is compiled, as those of
    ``calibration.observables`` are) and the loss with its gradient (reverse mode through the rollout, or
    forward mode with one tangent per parameter where ``observe.differentiation`` is "forward").
    Residuals are divided by ``observe.scale`` (default 1). optax's L-BFGS proposes each step in the
    unbounded variables; a step
    that does not lower the loss is halved (up to 30 times); where the L-BFGS direction does not
    descend at all its memory is reset and the step taken along the negative gradient. Returns a FitResult;
    ``progress(iteration, loss, values)`` is called after every iteration. The standard errors take
    J = dr/dx by central differences of +-``se_step`` in u (about +-1 % of a log-mapped parameter): a
    secant wide enough to span the time-step stairs of an impact (``calibration.observables``), whose
    slope inside a stair is not the observable's."""
    target = jnp.asarray(target, jnp.float64)
    if not bool(jnp.all(jnp.isfinite(target))):
        raise FitError(f"target {np.asarray(target).tolist()} is not allowed: every value must be finite")
    names = [p.name for p in parameters]
    if len(set(names)) != len(names):
        raise FitError(f"--vary {' '.join(names)} is not allowed: each parameter once")

    def values_of(u):
        return {p.name: p.from_unbounded(u[k]) for k, p in enumerate(parameters)}

    scale = float(getattr(observe, "scale", 1.0))

    def residual_of(u):
        return (observe(values_of(u)) - target) / scale

    # an observable of calibration.observables runs its own program: called as it is, not compiled around
    residual = residual_of if getattr(observe, "compiled", False) else jit(residual_of)
    if getattr(observe, "differentiation", "reverse") == "forward":
        def loss_and_grad(u):  # one tangent per parameter, the residuals computed once beside them
            r, J = jax.vmap(lambda t: jax.jvp(residual_of, (u,), (t,)), out_axes=(None, 1))(jnp.eye(u.shape[0]))
            return jnp.mean(r ** 2), 2.0 * (J.T @ r) / r.shape[0]
        value_and_grad = jit(loss_and_grad)
    else:
        value_and_grad = jit(jax.value_and_grad(lambda u: jnp.mean(residual_of(u) ** 2)))
    u = jnp.asarray([float(p.to_unbounded(p.initial)) for p in parameters])
    opt = optax.lbfgs(learning_rate=1.0, linesearch=None)
    state = opt.init(u)
    value, grad = value_and_grad(u)
    history = [float(value)]
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        updates, state = opt.update(grad, state, u)
        trial = _descend(residual, u, updates, history[-1])
        if trial is None:  # not a descent direction (curvature pairs of a non-convex stretch): steepest descent
            state = opt.init(u)
            trial = _descend(residual, u, -grad / max(float(jnp.linalg.norm(grad)), 1e-300), history[-1])
        if trial is None:
            break  # no step lowers the loss: at the optimum within round-off
        u = trial
        value, grad = value_and_grad(u)
        history.append(float(value))
        if progress:
            progress(iterations, history[-1], {k: float(v) for k, v in values_of(u).items()})
        if history[-1] < loss_tolerance or history[-2] - history[-1] <= step_tolerance * history[-2]:
            break
    x = np.asarray([float(v) for v in values_of(u).values()])
    r = np.asarray(residual(u))
    # Gauss-Newton: J = dr/dx by central differences of the compiled residuals in u (no third program), over
    # +-se_step: the pathwise derivative inside a time-step stair is not the slope of the observable
    dxdu = np.asarray([float(jax.grad(p.from_unbounded)(u[k])) for k, p in enumerate(parameters)])
    cols = []
    for k in range(len(parameters)):
        h = se_step
        e = np.zeros(len(parameters))
        e[k] = h
        cols.append((np.asarray(residual(u + e)) - np.asarray(residual(u - e))) / (2 * h) / dxdu[k])
    J = np.stack(cols, axis=1)
    n, p = r.shape[0], x.shape[0]
    s2 = float(np.sum(r * r)) / max(n - p, 1)
    try:
        se = np.sqrt(np.maximum(np.diag(s2 * np.linalg.inv(J.T @ J)), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(p, np.nan)
    return FitResult(parameters=names, fitted={k: float(v) for k, v in zip(names, x)},
                     standard_error={k: float(e) for k, e in zip(names, se)}, loss_initial=history[0],
                     loss_final=history[-1], iterations=iterations, loss_history=history,
                     observed=r * scale + np.asarray(target), target=np.asarray(target))


def _descend(residual, u, direction, loss, halvings=30):
    """u + t direction for the largest t = 2^-k (k < halvings) that lowers the loss below ``loss``; None if none does."""
    t = 1.0
    for _ in range(halvings):
        trial = u + t * direction
        r = residual(trial)
        if bool(jnp.all(jnp.isfinite(r))) and float(jnp.mean(r * r)) < loss:
            return trial
        t *= 0.5
    return None


DEFAULT_BOUNDS = {"restitution": (0.0, 1.0), "poisson_ratio": (0.0, 0.5), "friction": (0.0, math.inf)}
CSV_COLUMNS = ("impact_speed_m_s", "restitution")  # the header of a measured-restitution CSV (speed in m/s)


def material_key(text, option="--vary"):
    """A fittable Material field from 'KEY' or the case file's 'material.KEY'; FitError otherwise."""
    name = text.strip()
    section, dot_, field = name.rpartition(".")
    if dot_:
        if section != "material":
            raise FitError(f"{option} {name!r} is not allowed: only [material] keys are fitted, as "
                           f"material.KEY or KEY with KEY one of {', '.join(FITTABLE)}")
        name = field
    if name not in FITTABLE:
        raise FitError(f"{option} {text.strip()!r} is not allowed: fit one of {', '.join(FITTABLE)} "
                       "(or material.KEY)")
    return name


def parse_vary(text, material: Material) -> Parameter:
    """'KEY', 'KEY=START' or 'KEY=START:LO:HI' (KEY or material.KEY) -> Parameter (start: the
    material's value; bounds: DEFAULT_BOUNDS or (0, inf))."""
    name, _, rest = text.partition("=")
    name = material_key(name)
    if name not in FITTABLE:
        raise FitError(f"--vary {name!r} is not allowed: fit one of {', '.join(FITTABLE)}")
    lo, hi = DEFAULT_BOUNDS.get(name, (0.0, math.inf))
    start = getattr(material, name)
    if rest:
        try:
            nums = [float(x) for x in rest.split(":")]
        except ValueError:
            raise FitError(f"--vary {text!r} is not allowed: use KEY, KEY=START or KEY=START:LO:HI "
                           "with numbers") from None
        if len(nums) == 1:
            start = nums[0]
        elif len(nums) == 3:
            start, lo, hi = nums
        else:
            raise FitError(f"--vary {text!r} is not allowed: use KEY, KEY=START or KEY=START:LO:HI")
    return Parameter(name, float(start), float(lo), float(hi))


def read_restitution_csv(path):
    """(impact speeds [m/s], restitution [-]) from a CSV with the header ``CSV_COLUMNS`` (any order);
    FitError names the file, the line and what is wrong (missing column, a unit other than m/s, not a
    number)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise FitError(f"{path}: empty file; the first line must be the header {','.join(CSV_COLUMNS)}")
    header = [h.strip() for h in rows[0]]
    for col in CSV_COLUMNS:
        if col not in header:
            near = [h for h in header if h.startswith(col.split("_")[0] + "_")]
            hint = f" (found {near[0]!r}: give the speed in m/s as {col!r})" if near else ""
            raise FitError(f"{path}: column {col!r} is missing{hint}; the header must name {', '.join(CSV_COLUMNS)}")
    iv, ie = header.index(CSV_COLUMNS[0]), header.index(CSV_COLUMNS[1])
    speeds, values = [], []
    for k, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        try:
            v, e = float(row[iv]), float(row[ie])
        except (ValueError, IndexError):
            raise FitError(f"{path}, line {k}: {row!r} is not allowed: {CSV_COLUMNS[0]} and {CSV_COLUMNS[1]} "
                           "must be numbers") from None
        if not (math.isfinite(v) and math.isfinite(e)) or v <= 0:
            raise FitError(f"{path}, line {k}: impact speed {v} m/s, restitution {e} are not allowed: "
                           "need a finite speed > 0 and a finite restitution")
        speeds.append(v)
        values.append(e)
    if not speeds:
        raise FitError(f"{path}: no data rows below the header")
    return np.asarray(speeds), np.asarray(values)
