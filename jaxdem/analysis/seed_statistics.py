"""Comparing seeded results: the mean and standard error of a statistic over seeds, the difference of
two such means against their combined standard error, and the verdict on a claim of the paper.

For members A and B with means m_A, m_B and standard errors s_A, s_B over their seeds,
d = m_B - m_A is resolved when |d| > k sqrt(s_A^2 + s_B^2) (k = 2 by default). A claim is

    "same"     (A and B give the same bed):  reproduced when d is not resolved (no difference at
               k standard errors), not reproduced when it is;
    "higher"   (B above A) / "lower" (B below A):  reproduced when d is resolved in that direction,
               not reproduced when resolved the other way, inconclusive when not resolved.

Without a standard error (one seed) every verdict is "inconclusive at this scale".
"""
from __future__ import annotations

import math

import numpy as np

REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE = "reproduced", "not reproduced", "inconclusive at this scale"
CLAIMS = ("same", "higher", "lower")


def mean_sem(values):
    """(mean, standard error std(ddof=1)/sqrt(n)) of the values over seeds; the error is nan for n < 2."""
    v = np.asarray(values, float)
    if v.size == 0:
        raise ValueError("mean_sem needs at least one value")
    return float(np.mean(v)), (float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else float("nan"))


def difference(mean_a, sem_a, mean_b, sem_b):
    """(d = mean_b - mean_a, combined standard error sqrt(sem_a^2 + sem_b^2))."""
    return float(mean_b - mean_a), float(math.hypot(sem_a, sem_b))


def claim_verdict(claim, d, se, sigmas=2.0):
    """The verdict on a claim about B against A from their difference d and its standard error se."""
    if claim not in CLAIMS:
        raise ValueError(f"claim {claim!r} is not allowed: one of {', '.join(CLAIMS)}")
    if not (math.isfinite(se) and se > 0):
        return INCONCLUSIVE
    resolved = abs(d) > sigmas * se
    if claim == "same":
        return NOT_REPRODUCED if resolved else REPRODUCED
    if not resolved:
        return INCONCLUSIVE
    return REPRODUCED if (d > 0) == (claim == "higher") else NOT_REPRODUCED
