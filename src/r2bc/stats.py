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


# ---- decisions: tests with a margin, effect sizes, Holm, aggregates (r2bc.experiment.claims uses them) ---------

def welch_p(x, y, alternative: str, margin: float = 0.0) -> float:
    """Welch test of mean(x) - mean(y) against ``margin``: ``greater`` tests d > margin, ``less`` d < margin,
    ``two-sided`` d != margin. NaN where either side has under 2 values."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 2 or len(y) < 2:
        return math.nan
    if np.ptp(x) == 0 and np.ptp(y) == 0:  # no spread at all: the difference is exact
        d = x.mean() - y.mean()
        shown = {"greater": d > margin, "less": d < margin, "two-sided": d != margin}[alternative]
        return 0.0 if shown else 1.0
    return float(_st.ttest_ind(x - margin, y, equal_var=False, alternative=alternative).pvalue)


def tost_p(x, y, margin: float) -> float:
    """Equivalence of the means within +-margin (two one-sided Welch tests): the larger of their p-values."""
    return max(welch_p(x, y, "greater", -margin), welch_p(x, y, "less", margin))


def hedges_g(x, y) -> float:
    """Standardized mean difference (x - y) over the pooled standard deviation, small-sample corrected."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n, m = len(x), len(y)
    if n < 2 or m < 2:
        return math.nan
    pooled = math.sqrt(((n - 1) * x.var(ddof=1) + (m - 1) * y.var(ddof=1)) / (n + m - 2))
    if pooled == 0:
        return math.copysign(math.inf, x.mean() - y.mean()) if x.mean() != y.mean() else 0.0
    return float((x.mean() - y.mean()) / pooled * (1 - 3 / (4 * (n + m) - 9)))


def brown_forsythe_p(x, y) -> float:
    """Brown-Forsythe test of equal spread (Levene's around the median): two-sided p."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 2 or len(y) < 2 or (np.ptp(x) == 0 and np.ptp(y) == 0):
        return math.nan
    return float(_st.levene(x, y, center="median").pvalue)


def holm(pvalues) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values over one family (NaN stays NaN and is not counted)."""
    from statsmodels.stats.multitest import multipletests

    p = np.asarray(pvalues, dtype=float)
    out = np.full_like(p, math.nan)
    ok = ~np.isnan(p)
    if ok.any():
        out[ok] = multipletests(p[ok], method="holm")[1]
    return out


def iqm(scores) -> float:
    """Interquartile mean (rliable): the mean of the middle 50% of every score given."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=float).reshape(-1)))


def stratified_bootstrap(per_task: list, statistic, reps: int = 2000, seed: int = 0) -> np.ndarray:
    """``statistic`` (a function of a list of per-task score arrays) over ``reps`` resamples that redraw the runs
    within each task (rliable's stratified bootstrap). rliable.library would do this, but it needs arch < 8,
    which does not import with pandas 3: this is the same resampling, on numpy's generator."""
    rng = np.random.default_rng(seed)
    tasks = [np.asarray(t, dtype=float) for t in per_task]
    return np.array([statistic([t[rng.integers(0, len(t), len(t))] for t in tasks]) for _ in range(reps)])


def resampled_means(scores: np.ndarray, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Means of ``scores`` [S, C] over resampled rows and columns, one per resample: ``rows`` [R, S] and ``columns``
    [R, C] are indices (e.g. training seeds and the episodes or configurations every seed shares) -> [R]."""
    return scores[rows[:, :, None], columns[:, None, :]].mean((1, 2))


def iqm_difference(a_per_task: list, b_per_task: list, reps: int = 2000, seed: int = 0) -> dict:
    """IQM(a) - IQM(b) over every task's runs, with its 95% stratified bootstrap interval and one-sided p-values
    of the difference being <= 0 and >= 0."""
    a_boot = stratified_bootstrap(a_per_task, lambda ts: iqm(np.concatenate(ts)), reps, seed)
    b_boot = stratified_bootstrap(b_per_task, lambda ts: iqm(np.concatenate(ts)), reps, seed + 1)
    diff = a_boot - b_boot
    point = iqm(np.concatenate(a_per_task)) - iqm(np.concatenate(b_per_task))
    z = point / diff.std(ddof=1) if diff.std(ddof=1) > 0 else math.copysign(math.inf, point) if point else 0.0
    # one-sided p from the bootstrap's spread (normal approximation: the resamples' own tail stops at 1 / reps)
    return {"diff": point, "low": float(np.quantile(diff, 0.025)), "high": float(np.quantile(diff, 0.975)),
            "p_le_0": float(_st.norm.sf(z)), "p_ge_0": float(_st.norm.cdf(z))}


def aggregate_probability_of_improvement(a_per_task: list, b_per_task: list) -> float:
    """rliable's average probability of improvement of a over b across tasks."""
    from rliable import metrics

    return float(np.mean([metrics.probability_of_improvement(np.asarray(a, float)[:, None], np.asarray(b, float)[:, None])
                          for a, b in zip(a_per_task, b_per_task)]))
