"""Statistics of evaluation results: Wilson intervals, paired exact McNemar tests, cost ratios."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import binom, norm


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Unlike the normal ("Wald") interval it stays inside [0, 1] and keeps its coverage
    near 0 and 1 (E. B. Wilson, JASA 22 (1927); Newcombe, Stat. Med. 17 (1998)), which
    matters for success rates of 95 % and more on 500 trials.

    Parameters
    ----------
    successes : int
        Number of successes k, 0 <= k <= n.
    n : int
        Number of trials (> 0).
    confidence : float
        Two-sided confidence level, in (0, 1).

    Returns
    -------
    (low, high) : tuple of float
        ``(p̂ + z²/2n ∓ z sqrt(p̂(1-p̂)/n + z²/4n²)) / (1 + z²/n)``.
    """
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be > 0, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must lie in [0, {n}], got {successes}")
    if not 0 < confidence < 1:
        raise ValueError(f"wilson_interval: confidence must lie in (0, 1), got {confidence}")
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # k = 0 and k = n give exactly 0 and 1 in exact arithmetic; do not report rounding noise.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def ratio_summary(ratio: np.ndarray) -> dict[str, float | int]:
    """Mean, standard deviation (ddof = 1), median and count of finite cost ratios.

    Parameters
    ----------
    ratio : ndarray, (B,)
        J_policy / J_OCP per trajectory; NaN/inf entries (blown-up runs) are left out.

    Returns
    -------
    dict
        ``mean``, ``std``, ``median`` (NaN when empty; ``std`` NaN for one value) and ``n``.
    """
    r = np.asarray(ratio, dtype=float)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return {"mean": math.nan, "std": math.nan, "median": math.nan, "n": 0}
    return {
        "mean": float(r.mean()),
        "std": float(r.std(ddof=1)) if r.size > 1 else math.nan,
        "median": float(np.median(r)),
        "n": int(r.size),
    }


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> dict[str, float | int]:
    """Exact McNemar test of two policies' successes on the same states.

    Only the discordant states carry information: ``n_ab`` where ``a`` succeeds and
    ``b`` fails, ``n_ba`` the reverse. Under the null hypothesis that both policies
    succeed equally often, ``n_ab ~ Binomial(n_ab + n_ba, 1/2)``; the two-sided p-value
    is ``min(1, 2 · P(X ≤ min(n_ab, n_ba)))`` (McNemar, Psychometrika 12 (1947); the
    exact form of Fagerland et al., BMC Med. Res. Methodol. 13 (2013)).

    Parameters
    ----------
    a, b : ndarray of bool, (B,)
        Success of each policy on the same B states.

    Returns
    -------
    dict
        ``n`` (states), ``a_only`` (n_ab), ``b_only`` (n_ba), ``both``, ``neither``,
        ``diff`` (success-rate difference a − b) and ``p_value`` (1.0 without
        discordant states).
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"mcnemar_exact: a and b must be 1-D of the same length, got {a.shape} and {b.shape}")
    n_ab = int((a & ~b).sum())
    n_ba = int((~a & b).sum())
    m = n_ab + n_ba
    p = 1.0 if m == 0 else min(1.0, 2.0 * float(binom.cdf(min(n_ab, n_ba), m, 0.5)))
    return {"n": int(a.size), "a_only": n_ab, "b_only": n_ba, "both": int((a & b).sum()),
            "neither": int((~a & ~b).sum()), "diff": float(a.mean() - b.mean()) if a.size else math.nan,
            "p_value": p}


__all__ = ["wilson_interval", "ratio_summary", "mcnemar_exact"]
