"""Confidence intervals for the failure rates of the paper's tables (pure functions)."""

from __future__ import annotations

import math
from statistics import NormalDist


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n: (low, high) in [0, 1].

    The same as statsmodels' ``proportion_confint(k, n, alpha=1 - confidence,
    method="wilson")``. Unlike the normal approximation it stays inside [0, 1] and is
    sensible at 0 or n failures, which small evaluations (N = 40) often give.
    """
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"wilson_interval: expected 0 <= k <= n and n > 0, got k={k}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"wilson_interval: confidence must be in (0, 1), got {confidence}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # exact at the ends (rounding leaves 1e-17 above 0 at k = 0, below 1 at k = n)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def newcombe_interval(
    k1: int, n1: int, k2: int, n2: int, confidence: float = 0.95
) -> tuple[float, float]:
    """Newcombe's hybrid score interval of the difference k1 / n1 - k2 / n2 of two
    independent proportions, built from their :func:`wilson_interval`: (low, high) in
    [-1, 1].

    The same as statsmodels' ``confint_proportions_2indep(k1, n1, k2, n2,
    method="newcomb")`` (Newcombe 1998, method 10). Whether one method fails less often
    than another is whether this interval of their failure rates lies below zero.
    """
    l1, u1 = wilson_interval(k1, n1, confidence)
    l2, u2 = wilson_interval(k2, n2, confidence)
    p1, p2 = k1 / n1, k2 / n2
    d = p1 - p2
    return d - math.hypot(p1 - l1, u2 - p2), d + math.hypot(u1 - p1, p2 - l2)
