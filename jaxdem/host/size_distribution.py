"""Particle size distributions on the host: what sizes a case's particles are drawn with.

A size is the diameter d of the volume-equivalent sphere [m] (what laser diffraction reports). A particle
of size d is the case's shape scaled at fixed aspect ratio and blockiness so that its volume-equivalent
diameter is d (``scale_of``). Three distributions:

- ``Monodisperse(d)``: every particle the case's shape as given.
- ``Lognormal(d50, gsd, basis, lo, hi)``: ln d normal with median d50 and standard deviation ln(gsd) on the
  stated basis ("volume": d50 is the volume-weighted median, "number": the count median), truncated to
  [lo, hi]. A lognormal by volume is a lognormal by number with the same gsd and the number median
  d50 exp(-3 ln(gsd)^2) (Hatch-Choate); the truncation is the same on both bases.
- ``SizeClasses(edges, volume_fractions)``: a measured table of size classes [d_low, d_high) with the
  volume fraction in each (normalised to 1); within a class the number of particles is uniform in ln d.

``sample(n, rng)`` draws n sizes by number (what a bed of n particles is made of); ``support`` is the
smallest and largest size that can be drawn (the time step comes from the smallest, the neighbour reach
from the largest), ``mean_volume`` the expected particle volume [m^3] (the stream's particles per batch).
``volume_quantiles(sizes)`` reads d10/d50/d90 by volume off drawn sizes.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.special import ndtr, ndtri

SIGMA_BOUND = 2.5  # default truncation of a lognormal: d50 gsd^(-/+2.5), 98.8 % of the basis' distribution


def _sphere_volume(d):
    return math.pi / 6.0 * np.asarray(d, np.float64) ** 3


@dataclasses.dataclass(frozen=True)
class Monodisperse:
    """One diameter [m] (``size_distribution = "mono"``)."""
    diameter: float

    @property
    def support(self):
        """(d_min, d_max) [m] that can be drawn: the one diameter."""
        return self.diameter, self.diameter

    @property
    def mean_volume(self):
        """The particle volume [m^3] of the volume-equivalent sphere."""
        return float(_sphere_volume(self.diameter))

    def sample(self, n, rng=None):
        """(n,) diameters [m]: all the one diameter."""
        return np.full(n, self.diameter)


@dataclasses.dataclass(frozen=True)
class Lognormal:
    """A lognormal distribution of volume-equivalent diameters: median d50 [m] of the volume (or number)
    distribution, geometric standard deviation gsd, truncated to lo <= d <= hi [m]."""
    d50: float
    gsd: float
    basis: str = "volume"  # "volume" or "number": what d50 is the median of
    lo: float = 0.0
    hi: float = math.inf

    @property
    def sigma(self):
        """ln(gsd), the standard deviation of ln d."""
        return math.log(self.gsd)

    @property
    def number_median(self):
        """The number-weighted median diameter [m] (Hatch-Choate: d50_volume exp(-3 sigma^2))."""
        return self.d50 * math.exp(-3.0 * self.sigma**2) if self.basis == "volume" else self.d50

    @property
    def support(self):
        """(d_min, d_max) [m] that can be drawn: the truncation."""
        return self.lo, self.hi

    def _bounds(self):
        mu, s = math.log(self.number_median), self.sigma
        return (math.log(self.lo) - mu) / s, (math.log(self.hi) - mu) / s

    @property
    def mean_volume(self):
        """E[pi d^3 / 6] by number of the truncated lognormal: exp(3 mu + 9 s^2 / 2) times the truncation's
        ratio [Phi(b - 3 s) - Phi(a - 3 s)] / [Phi(b) - Phi(a)] (a, b the standardised bounds)."""
        mu, s = math.log(self.number_median), self.sigma
        a, b = self._bounds()
        ratio = (ndtr(b - 3 * s) - ndtr(a - 3 * s)) / (ndtr(b) - ndtr(a))
        return math.pi / 6.0 * math.exp(3 * mu + 4.5 * s**2) * float(ratio)

    def sample(self, n, rng):
        """n sizes by number: the inverse normal CDF of uniforms between the bounds' probabilities."""
        a, b = self._bounds()
        u = rng.uniform(ndtr(a), ndtr(b), n)
        return np.clip(np.exp(math.log(self.number_median) + self.sigma * ndtri(u)), self.lo, self.hi)


@dataclasses.dataclass(frozen=True)
class SizeClasses:
    """A table of size classes: class edges [m] and the volume fraction in each; within a class the number
    is uniform in ln d."""
    edges: tuple  # ((d_low, d_high), ...) [m], non-overlapping, increasing
    volume_fractions: tuple  # the volume fraction in each class (normalised to 1)

    def _class_mean_volume(self):
        lo, hi = np.asarray(self.edges, np.float64).T
        # number uniform in ln d within a class: E[d^3] = (hi^3 - lo^3) / (3 ln(hi / lo))
        return math.pi / 6.0 * (hi**3 - lo**3) / (3.0 * np.log(hi / lo))

    def number_fractions(self):
        """Number fraction per class: volume fraction / mean particle volume of the class, normalised."""
        w = np.asarray(self.volume_fractions, np.float64) / self._class_mean_volume()
        return w / w.sum()

    @property
    def support(self):
        """(d_min, d_max) [m] of the classes with a fraction > 0."""
        used = [e for e, f in zip(self.edges, self.volume_fractions) if f > 0]
        return used[0][0], used[-1][1]

    @property
    def mean_volume(self):
        """The number-mean particle volume [m^3]."""
        return float(np.sum(self.number_fractions() * self._class_mean_volume()))

    def sample(self, n, rng):
        """(n,) diameters [m]: a class by its number fraction, then uniform in ln d within it."""
        k = rng.choice(len(self.edges), size=n, p=self.number_fractions())
        lo, hi = np.asarray(self.edges, np.float64)[k].T
        return lo * (hi / lo) ** rng.uniform(0.0, 1.0, n)


def volume_quantiles(sizes, q=(0.1, 0.5, 0.9)):
    """The sizes below which the fractions q of the drawn particles' volume lie (d10, d50, d90 by volume)."""
    d = np.sort(np.asarray(sizes, np.float64))
    v = np.cumsum(d**3)
    v /= v[-1]
    return tuple(float(d[min(np.searchsorted(v, x), len(d) - 1)]) for x in q)


def read_size_table(path):
    """A measured size table from a CSV file: a header row naming the columns d_low, d_high (class edges in
    metres) and volume_fraction (any non-negative numbers: fractions or percent, normalised), then one row per
    class. Returns [[d_low, d_high, volume_fraction], ...]; ValueError naming the file and row if malformed."""
    import csv  # only a case with a size table reads one

    with open(path, newline="", encoding="utf-8-sig") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"size table {path!r} is empty: a header d_low,d_high,volume_fraction and one row per class")
    head = [h.strip().lower() for h in rows[0]]
    want = ("d_low", "d_high", "volume_fraction")
    if any(w not in head for w in want):
        raise ValueError(f"size table {path!r}: the header {rows[0]!r} must name the columns {', '.join(want)} "
                         "(class edges in m, the volume fraction in each class)")
    cols = [head.index(w) for w in want]
    out = []
    for k, r in enumerate(rows[1:], start=2):
        try:
            out.append([float(r[c]) for c in cols])
        except (ValueError, IndexError):
            raise ValueError(f"size table {path!r} row {k}: {r!r} is not three numbers d_low, d_high, "
                             "volume_fraction") from None
    return out


def check_size_classes(classes):
    """None if ``classes`` ([[d_low, d_high, volume_fraction], ...]) is a usable table, else what is wrong."""
    if not isinstance(classes, (list, tuple)) or not classes:
        return "must be a non-empty list of [d_low, d_high, volume_fraction] rows"
    prev = 0.0
    for k, row in enumerate(classes):
        if not isinstance(row, (list, tuple)) or len(row) != 3 or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in row):
            return f"row {k} = {row!r} is not three finite numbers [d_low, d_high, volume_fraction]"
        lo, hi, f = row
        if not 0 < lo < hi:
            return f"row {k} = {list(row)!r}: need 0 < d_low < d_high [m]"
        if lo < prev * (1 - 1e-12):
            return f"row {k} = {list(row)!r}: the classes must be in increasing order and not overlap"
        if f < 0:
            return f"row {k} = {list(row)!r}: a volume fraction cannot be negative"
        prev = hi
    if sum(r[2] for r in classes) <= 0:
        return "the volume fractions sum to 0: at least one class must hold particles"
    return None


def scale_of(sizes, reference_diameter):
    """Per-particle factor that scales the case's shape (volume-equivalent diameter ``reference_diameter``)
    to the drawn sizes (all lengths of a particle are multiplied by it)."""
    return np.asarray(sizes, np.float64) / reference_diameter
