"""Small statistics shared by the trainers (the tables have their own, in ``analysis.metrics``)."""
from __future__ import annotations

from functools import lru_cache


@lru_cache(maxsize=65536)
def wilson(successes: int, n: int) -> tuple[float, float]:
    """95% Wilson interval (low, high) of ``successes`` out of ``n`` (scipy.stats.binomtest);
    (0, 1) when n is 0."""
    from scipy.stats import binomtest

    if n <= 0:
        return (0.0, 1.0)
    ci = binomtest(int(successes), int(n)).proportion_ci(0.95, method="wilson")
    return float(ci.low), float(ci.high)
