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


def final_rows(results: pd.DataFrame) -> pd.DataFrame:
    """The rows of each task's last evaluation point."""
    return results[results["eval_point"] == results.groupby("task")["eval_point"].transform("max")]


def summarize(results: pd.DataFrame, value: str = "normalized_score", confidence: float = 0.99) -> pd.DataFrame:
    """Mean and CI of ``value`` over training seeds per (task, method, evaluation point); ``demos`` is the mean
    number of demonstrations actually given at that point, ``values`` the per-seed values in seed order."""
    rows = []
    for (task, method, point), group in results.groupby(["task", "method", "eval_point"], sort=False):
        mean, half = mean_ci(group[value], confidence)
        rows.append({"task": task, "method": method, "eval_point": point, "demos": group["demos"].mean(),
                     "labelled_steps": group["labelled_steps"].mean(), "mean": mean, "ci": half,
                     "n_seeds": len(group), "values": list(group.sort_values("seed")[value]) if "seed" in group
                     else list(group[value])})
    return pd.DataFrame(rows)


def probability_of_improvement(x, y) -> float:
    """P(X > Y) for one score of X and one of Y drawn at random (ties count half): the Mann-Whitney U / nm."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    return float(((x > y) + 0.5 * (x == y)).mean())


def welch_greater(x, y) -> tuple[float, float]:
    """One-tailed Welch t-test of mean(x) > mean(y): (t, p). NaN where either side has under 2 values."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 2 or len(y) < 2:
        return math.nan, math.nan
    res = _st.ttest_ind(x, y, equal_var=False, alternative="greater")
    return float(res.statistic), float(res.pvalue)


def compare_to_baselines(results: pd.DataFrame, method: str = "r2bc", value: str = "normalized_score") -> pd.DataFrame:
    """Per task and budget: ``method`` against every other method, Welch one-tailed p and P(improvement)."""
    rows = []
    for (task, demos), group in results.groupby(["task", "demos"]):
        ours = group[group.method == method][value]
        if ours.empty:
            continue
        for other, theirs in group[group.method != method].groupby("method")[value]:
            t, p = welch_greater(ours, theirs)
            rows.append({"task": task, "demos": demos, "baseline": other, "mean": ours.mean(),
                         "baseline_mean": theirs.mean(), "t": t, "p_greater": p,
                         "p_improvement": probability_of_improvement(ours, theirs)})
    return pd.DataFrame(rows)
