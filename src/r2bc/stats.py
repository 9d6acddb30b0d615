"""Statistics over a results table: pure functions of numbers, no side effects."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats as _st


def mean_ci(values, confidence: float = 0.99) -> tuple[float, float]:
    """Mean and the half-width of its Student-t confidence interval (the paper's 99% over training seeds).

    One value has no interval: the half-width is NaN.
    """
    x = np.asarray(values, dtype=float)
    n = len(x)
    if n == 0:
        raise ValueError("mean_ci of no values")
    mean = float(x.mean())
    if n < 2:
        return mean, math.nan
    half = float(_st.t.ppf(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, half


def summarize(results: pd.DataFrame, value: str = "normalized_score", confidence: float = 0.99) -> pd.DataFrame:
    """Mean and CI of ``value`` over training seeds per (task, method, demos)."""
    rows = []
    for (task, method, demos), group in results.groupby(["task", "method", "demos"], sort=False):
        mean, half = mean_ci(group[value], confidence)
        rows.append({"task": task, "method": method, "demos": demos, "labelled_steps": group["labelled_steps"].mean(),
                     "mean": mean, "ci": half, "n_seeds": len(group)})
    return pd.DataFrame(rows)
