"""The paper's simulated claims, each with a stated decision rule: holds, fails or inconclusive.

Every claim is decided from one-sided tests at the final budget over training seeds (Welch's t; an equivalence
test, TOST, for "comparable"; Brown-Forsythe for spread; a stratified bootstrap of the IQM for "less reliable"),
the report's comparisons adjusted together by Holm-Bonferroni (its family), each beside an effect
size (Hedges' g, or the ratio of spreads). A comparison *holds* when its rule is met at ``ALPHA`` after the
adjustment, *fails* when the opposite is shown at the same level, and is *inconclusive* otherwise — and always
when a method has fewer than ``MIN_SEEDS`` seeds there. A claim holds when every comparison it makes holds,
fails when any fails, and is inconclusive otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from r2bc.stats import (brown_forsythe_p, final_rows, hedges_g, holm, iqm_difference, tost_p,
                                   welch_p)

ALPHA = 0.05
MARGIN = 0.05
"""Normalized score: differences within +-MARGIN count as parity (non-inferiority and equivalence tests)."""
MIN_SEEDS = 3
"""Fewer training seeds than this on either side: no test is run, the comparison is inconclusive."""

RULES = {
    "C1": f"per task, non-inferiority: R2BC - JBC > -{MARGIN} (one-sided Welch); fails if R2BC - JBC < -{MARGIN} "
          f"is shown",
    "C2": f"per task and baseline, equivalence within +-{MARGIN} (TOST, Welch); fails if a difference beyond "
          f"the margin is shown, either way",
    "C3": "per task, R2BC's loss gap < JBC's (one-sided Welch); fails if R2BC's is shown larger",
    "C4": "per offline variant, its IQM over all tasks' runs below R2BC's (95% stratified bootstrap), or its spread "
          "larger on some task (Brown-Forsythe, the variant's standard deviation above R2BC's); fails if its IQM is "
          "shown above R2BC's and no larger spread is shown",
    "C5": "on transport, R2BC > centralized R2BC (one-sided Welch); fails if centralized is shown better",
    "C6": f"per task, non-inferiority: Dec-JBC - JBC > -{MARGIN} (one-sided Welch); fails if < -{MARGIN} is shown",
}


@dataclass
class Comparison:
    label: str
    means: str
    for_p: float
    """p of the test that, significant, makes the comparison hold"""
    against_p: float
    """p of the test that, significant, makes it fail"""
    effect: str
    note: str = ""
    outcome: str = ""
    adj_for: float = math.nan
    adj_against: float = math.nan


@dataclass
class Claim:
    claim: str
    text: str
    comparisons: list = field(default_factory=list)
    needs: str = ""
    """why the claim could not be tested at all (a method or task missing)"""

    @property
    def verdict(self) -> str:
        if not self.comparisons:
            return "not tested"
        outcomes = [c.outcome for c in self.comparisons]
        return "fails" if "fails" in outcomes else "holds" if all(o == "holds" for o in outcomes) else "inconclusive"

    @property
    def holds(self):
        """True, False, or None (inconclusive, not tested): for callers that want a boolean."""
        return {"holds": True, "fails": False}.get(self.verdict)

    @property
    def evidence(self) -> str:
        return "; ".join(f"{c.label}: {c.means}, {c.effect}, p = {_p(c.adj_for if c.adj_for == c.adj_for else c.adj_against)}"
                         f"{(' (' + c.note + ')') if c.note and (c.outcome == 'fails' or 'seeds' in c.note) else ''}"
                         f" → {c.outcome}" for c in self.comparisons) \
            or self.needs or "no data"


def _p(p: float) -> str:
    return "–" if p != p else f"{p:.3g}"


def _scores(final, task, method, value="normalized_score") -> np.ndarray:
    return final[(final.task == task) & (final.method == method)][value].to_numpy(dtype=float)


def _enough(*arrays) -> bool:
    return all(len(a) >= MIN_SEEDS for a in arrays)


def _difference(label, a, b, names, for_p, against_p, note="") -> Comparison:
    return Comparison(label, f"{names[0]} {a.mean():.3f} vs {names[1]} {b.mean():.3f}", for_p, against_p,
                      f"g = {hedges_g(a, b):+.2f}", note if _enough(a, b) else f"n = {len(a)}, {len(b)}: too few seeds")


def check_claims(results) -> list[Claim]:
    """C1-C6 at the final budget of ``results`` (a sweep's long table), decided as the module says."""
    final = final_rows(results)
    tasks = list(dict.fromkeys(results.task))
    methods = set(results.method)
    claims = [Claim("C1", "R2BC at parity with or better than JBC at the final budget on all four tasks"),
              Claim("C2", "R2BC comparable to DAgger and DART"),
              Claim("C3", "R2BC's train-test loss gap below JBC's (final budget, every task)"),
              Claim("C4", "Offline variants less reliable than R2BC (lower IQM, or larger spread on some task)"),
              Claim("C5", "Centralized R2BC worse than R2BC on transport"),
              Claim("C6", "Decentralized JBC at least as good as JBC on balance and transport")]
    c1, c2, c3, c4, c5, c6 = claims

    def non_inferior(claim, ours, theirs, on_tasks, names):
        if not {ours, theirs} <= methods:
            claim.needs = f"needs {ours} and {theirs}"
            return
        for t in on_tasks:
            a, b = _scores(final, t, ours), _scores(final, t, theirs)
            if len(a) and len(b):
                claim.comparisons.append(_difference(t, a, b, names, welch_p(a, b, "greater", -MARGIN),
                                                     welch_p(a, b, "less", -MARGIN)))

    non_inferior(c1, "r2bc", "jbc", tasks, ("R2BC", "JBC"))
    for baseline, name in (("dagger", "DAgger"), ("dart", "DART")):
        if baseline not in methods:
            continue
        for t in tasks:
            a, b = _scores(final, t, "r2bc"), _scores(final, t, baseline)
            if len(a) and len(b):
                against = min(welch_p(a, b, "greater", MARGIN), welch_p(a, b, "less", -MARGIN))
                side = "R2BC better" if a.mean() > b.mean() else f"{name} better"
                c2.comparisons.append(_difference(f"{t} vs {name}", a, b, ("R2BC", name), tost_p(a, b, MARGIN),
                                                  min(1.0, 2 * against), note=side))
    if not c2.comparisons:
        c2.needs = "needs dagger or dart"

    if {"r2bc", "jbc"} <= methods:
        for t in tasks:
            a, b = _scores(final, t, "r2bc", "loss_gap"), _scores(final, t, "jbc", "loss_gap")
            a, b = a[np.isfinite(a)], b[np.isfinite(b)]
            if len(a) and len(b):
                comparison = _difference(t, a, b, ("R2BC gap", "JBC"), welch_p(a, b, "less"), welch_p(a, b, "greater"))
                comparison.means = f"R2BC gap {a.mean():.4f} vs JBC {b.mean():.4f}"
                c3.comparisons.append(comparison)

    for variant in ("offline_noop", "offline_random"):
        if variant not in methods or "r2bc" not in methods:
            continue
        ours = [_scores(final, t, "r2bc") for t in tasks]
        theirs = [_scores(final, t, variant) for t in tasks]
        if not all(len(a) and len(b) for a, b in zip(ours, theirs)):
            continue
        d = iqm_difference(ours, theirs)
        spreads = []
        for t, a, b in zip(tasks, ours, theirs):
            if b.std(ddof=1) > a.std(ddof=1):
                spreads.append((brown_forsythe_p(a, b), t, b.std(ddof=1) / max(a.std(ddof=1), 1e-12)))
        best = min(spreads, default=(math.nan, "", math.nan))
        tested = [d["p_le_0"]] + [p for p, _, _ in spreads if p == p]
        comparison = Comparison(  # either test may show it: Bonferroni over the tests this comparison makes
            variant, f"IQM R2BC - {variant} = {d['diff']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]",
            min(1.0, len(tested) * min(tested)), d["p_ge_0"],
            f"spread ratio {best[2]:.2f} on {best[1]}" if best[1] else "its spread nowhere larger",
            "" if all(_enough(a, b) for a, b in zip(ours, theirs)) else "too few seeds")
        c4.comparisons.append(comparison)
    if not c4.comparisons:
        c4.needs = "needs offline_noop or offline_random on every task"

    if {"r2bc", "central_r2bc"} <= methods and "transport" in tasks:
        a, b = _scores(final, "transport", "r2bc"), _scores(final, "transport", "central_r2bc")
        c5.comparisons.append(_difference("transport", a, b, ("R2BC", "centralized"), welch_p(a, b, "greater"),
                                          welch_p(a, b, "less")))
    else:
        c5.needs = "needs central_r2bc on transport"

    non_inferior(c6, "dec_jbc", "jbc", [t for t in ("balance", "transport") if t in tasks], ("Dec-JBC", "JBC"))
    _decide(claims)
    return claims


def _decide(claims: list[Claim]) -> None:
    """Holm over the report's comparisons — each one's smaller p, a directional decision (Shaffer 1980: Holm
    with the direction read from the test that is significant) — then each comparison's outcome."""
    comparisons = [c for claim in claims for c in claim.comparisons if "too few seeds" not in c.note]
    adjusted = holm([min(c.for_p, c.against_p) for c in comparisons])
    for c, p in zip(comparisons, adjusted):
        holds = c.for_p <= c.against_p
        c.adj_for, c.adj_against = (p, math.nan) if holds else (math.nan, p)
        c.outcome = ("holds" if holds else "fails") if p < ALPHA else "inconclusive"
    for claim in claims:
        for c in claim.comparisons:
            c.outcome = c.outcome or "inconclusive"
