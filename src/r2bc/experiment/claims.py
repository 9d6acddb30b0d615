"""The paper's simulated claims, each beside the paper's own sentence and the test that sentence implies.

"Outperforms or achieves parity" is a non-inferiority claim (with "better" reported where superiority is shown
too); "similar" / "on par" is an equivalence claim (TOST); "significantly better / worse" is a superiority claim.
Every claim is decided at the final budget over training seeds (Welch's t; TOST; Brown-Forsythe for spread; a
stratified bootstrap of the IQM for "less reliable"), all the report's comparisons adjusted together by
Holm-Bonferroni (one family), each beside an effect size (Hedges' g, or the ratio of spreads).

A comparison *holds* when its rule is met at ``ALPHA`` after the adjustment (*better* when a non-inferiority
that holds is also shown superior: tested after it, at the same Holm step — a fixed sequence), *fails* when
the opposite is shown at the same level, and is *inconclusive* otherwise — and always when a method has fewer
than ``MIN_SEEDS`` seeds there. A comparison on a task that cannot tell methods apart is *saturated*: standing
still already scores ``SATURATED`` or more on its normalized scale, or both methods score within ``MARGIN`` of
the expert's 1.0. A saturated comparison is no evidence either way: it is left out of the Holm family and of the
verdict. A claim holds when every comparison it tests holds, fails when any fails, is inconclusive otherwise,
and is saturated when every comparison it could make is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from r2bc.evaluate import SATURATED
from r2bc.stats import (brown_forsythe_p, final_rows, hedges_g, holm, iqm_difference, tost_p, welch_p)
from r2bc.tasks import PAPER_TASKS

ALPHA = 0.05
MARGIN = 0.05
"""Normalized score: differences within +-MARGIN count as parity (non-inferiority and equivalence tests)."""
MIN_SEEDS = 3
"""Fewer training seeds than this on either side: no test is run, the comparison is inconclusive."""

NON_INFERIORITY, EQUIVALENCE, SUPERIORITY = "non-inferiority", "equivalence", "superiority"
ONLINE_BASELINES = (("dagger", "DAgger"), ("dart", "DART"), ("dec_dagger", "Dec-DAgger"), ("dec_dart", "Dec-DART"))


@dataclass(frozen=True)
class PaperClaim:
    id: str
    says: str
    """the paper's sentence, quoted"""
    where: str
    test: str
    """the test the sentence implies, and why"""

    @property
    def short(self) -> str:
        """The test's kind and scope, without its formula: each clause's words before its colon."""
        return "; ".join(part.split(":")[0].strip() for part in self.test.split("; ") if ":" in part) or self.test


PAPER = {c.id: c for c in [
    PaperClaim("C1", "in all simulated domains, R2BC outperforms or achieves parity with the oracle JBC method",
               "§VI-B", f"{NON_INFERIORITY} per task: R2BC - JBC > -{MARGIN} (one-sided Welch; 'or achieves "
               f"parity' admits a small deficit, 'outperforms' is reported as better where R2BC - JBC > 0 is shown "
               f"too); fails where R2BC - JBC < -{MARGIN} is shown"),
    PaperClaim("C2", "In each case, R2BC outperforms or achieves parity with all baseline oracle methods",
               "Fig. 2 caption", f"{NON_INFERIORITY} per task against DAgger and DART, each with the joint network "
               f"the paper leaves unnamed and with N decentralized ones: R2BC - it > -{MARGIN}; fails where "
               f"R2BC - it < -{MARGIN} is shown"),
    PaperClaim("C2s", "R2BC achieves similar performance to both privileged online baselines", "§VI-C",
               f"{EQUIVALENCE} per task against the same four: -{MARGIN} < R2BC - it < {MARGIN} (TOST, Welch; 'similar' "
               f"is parity both ways); fails where a difference beyond ±{MARGIN} is shown, either way"),
    PaperClaim("C3", "R2BC reduces the train–test loss gap compared to JBC", "Fig. 3 caption",
               f"{SUPERIORITY} per task: R2BC's loss gap < JBC's (one-sided Welch); fails where it is shown larger"),
    PaperClaim("C4", "overall they are unreliable and prone to high variance across tasks", "§VI-D (offline R2BC)",
               "per offline variant: its IQM over the tasks' runs below R2BC's (95% stratified bootstrap), or its "
               "spread larger on some task (Brown-Forsythe, its standard deviation above R2BC's); fails where its "
               "IQM is shown above R2BC's and no larger spread is shown"),
    PaperClaim("C5", "Centralized R2BC performs ... significantly worse in transport", "§VI-D",
               f"{SUPERIORITY} on transport: R2BC > centralized R2BC (one-sided Welch); fails where centralized is "
               "shown better"),
    PaperClaim("C6", "Decentralized JBC performs on par with JBC in the navigation and buzz wire tasks, and "
               "significantly better than JBC in the balance and transport tasks", "§VI-D",
               f"{SUPERIORITY} on balance and transport: Dec-JBC > JBC (one-sided Welch), fails where JBC is shown "
               f"better; {EQUIVALENCE} on navigation and buzz wire: -{MARGIN} < Dec-JBC - JBC < {MARGIN} (TOST)"),
]}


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
    better_p: float = math.nan
    """non-inferiority: p of superiority, tested once non-inferiority holds"""
    saturated: str = ""
    """why the task cannot decide this comparison, or empty"""

    @property
    def tested(self) -> bool:
        return not self.saturated and "too few seeds" not in self.note


@dataclass
class Claim:
    claim: str
    text: str
    comparisons: list = field(default_factory=list)
    needs: str = ""
    """why the claim could not be tested at all (a method or task missing)"""

    @property
    def paper(self) -> PaperClaim:
        return PAPER[self.claim]

    @property
    def verdict(self) -> str:
        if not self.comparisons:
            return "not tested"
        outcomes = [c.outcome for c in self.comparisons if c.outcome != "saturated"]
        if not outcomes:
            return "saturated"
        if "fails" in outcomes:
            return "fails"
        return "holds" if all(o in ("holds", "better") for o in outcomes) else "inconclusive"

    @property
    def holds(self):
        """True, False, or None (inconclusive, saturated, not tested): for callers that want a boolean."""
        return {"holds": True, "fails": False}.get(self.verdict)

    @property
    def evidence(self) -> str:
        parts = []
        for c in self.comparisons:
            if c.saturated:
                parts.append(f"{c.label}: {c.means} → saturated ({c.saturated})")
                continue
            p = c.adj_for if c.adj_for == c.adj_for else c.adj_against
            note = f" ({c.note})" if c.note and (c.outcome == "fails" or "seeds" in c.note) else ""
            better = f", better p = {_p(c.better_p)}" if c.outcome == "better" else ""
            parts.append(f"{c.label}: {c.means}, {c.effect}, p = {_p(p)}{better}{note} → {c.outcome}")
        return "; ".join(parts) or self.needs or "no data"


def _p(p: float) -> str:
    return "–" if p != p else f"{p:.3g}"


def _scores(final, task, method, value="normalized_score") -> np.ndarray:
    return final[(final.task == task) & (final.method == method)][value].to_numpy(dtype=float)


def _enough(*arrays) -> bool:
    return all(len(a) >= MIN_SEEDS for a in arrays)


def _difference(label, a, b, names, for_p, against_p, note="") -> Comparison:
    return Comparison(label, f"{names[0]} {a.mean():.3f} vs {names[1]} {b.mean():.3f}", for_p, against_p,
                      f"g = {hedges_g(a, b):+.2f}", note if _enough(a, b) else f"n = {len(a)}, {len(b)}: too few seeds")


def headroom(references: dict) -> dict:
    """task -> standing still on its normalized scale (random 0, the expert 1), where the reference says."""
    out = {}
    for task, ref in (references or {}).items():
        if ref.get("still_return") is not None and ref["expert_return"] != ref["random_return"]:
            out[task] = (ref["still_return"] - ref["random_return"]) / (ref["expert_return"] - ref["random_return"])
    return out


def saturation(task: str, still: dict, *score_arrays) -> str:
    """Why a comparison on ``task`` between these scores cannot tell the methods apart, or ''."""
    if still.get(task, -math.inf) >= SATURATED:
        return f"standing still scores {still[task]:.2f} on {task}"
    if score_arrays and all(len(a) and a.mean() >= 1 - MARGIN for a in score_arrays):
        return f"both within {MARGIN} of the expert"
    return ""


def paper_task(task: str) -> str:
    """The paper's task a run's task is (``transport[horizon=500]`` is transport, longer), else the task itself."""
    return task.partition("[")[0]


def _scope(tasks: list[str], wanted=PAPER_TASKS) -> str:
    """'on all four tasks', or which of them this table holds (a claim made on four refuses to say all four)."""
    missing = [t for t in wanted if t not in {paper_task(x) for x in tasks}]
    if not missing:
        return "on all four tasks"
    ran = [t for t in tasks if paper_task(t) in wanted] or tasks
    return f"on {', '.join(ran)} only ({', '.join(missing)} not in this table)"


def check_claims(results, references: Optional[dict] = None) -> list[Claim]:
    """The claims at the final budget of ``results`` (a sweep's long table), decided as the module says;
    ``references``: task -> its reference.json (random, expert and standing-still returns), for saturation."""
    final = final_rows(results)
    tasks = list(dict.fromkeys(results.task))
    methods = set(results.method)
    still = headroom(references)
    scope = _scope(tasks)
    online = ", ".join(name for m, name in ONLINE_BASELINES if m in methods) or "DAgger and DART"
    claims = {c: Claim(c, t) for c, t in [
        ("C1", f"R2BC at parity with or better than JBC at the final budget {scope}"),
        ("C2", f"R2BC at parity with or better than {online} {scope}"),
        ("C2s", f"R2BC within the margin of {online} {scope}"),
        ("C3", f"R2BC's train-test loss gap below JBC's at the final budget {scope}"),
        ("C4", "Offline variants less reliable than R2BC (lower IQM, or larger spread on some task)"),
        ("C5", "Centralized R2BC worse than R2BC on transport"),
        ("C6", "Decentralized JBC better than JBC on balance and transport, on par on navigation and buzz wire")]}

    def pair(claim, t, ours, theirs, names, test, value="normalized_score"):
        a, b = _scores(final, t, ours, value), _scores(final, t, theirs, value)
        if value != "normalized_score":
            a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if not (len(a) and len(b)):
            return
        label = f"{t} vs {names[1]}" if claim.claim in ("C2", "C2s") else t
        if test == NON_INFERIORITY:
            c = _difference(label, a, b, names, welch_p(a, b, "greater", -MARGIN), welch_p(a, b, "less", -MARGIN))
            c.better_p = welch_p(a, b, "greater")
        elif test == EQUIVALENCE:
            against = min(welch_p(a, b, "greater", MARGIN), welch_p(a, b, "less", -MARGIN))
            side = f"{names[0]} better" if a.mean() > b.mean() else f"{names[1]} better"
            c = _difference(label, a, b, names, tost_p(a, b, MARGIN), min(1.0, 2 * against), note=side)
        elif value == "loss_gap":
            c = _difference(label, a, b, names, welch_p(a, b, "less"), welch_p(a, b, "greater"))
            c.means = f"{names[0]} gap {a.mean():.4f} vs {names[1]} {b.mean():.4f}"
        else:
            c = _difference(label, a, b, names, welch_p(a, b, "greater"), welch_p(a, b, "less"))
        scores = (_scores(final, t, ours), _scores(final, t, theirs))
        c.saturated = saturation(t, still, *scores)
        claim.comparisons.append(c)

    def needs(claim, *wanted):
        missing = [m for m in wanted if m not in methods]
        if missing:
            claim.needs = f"needs {' and '.join(missing)}"
        return not missing

    if needs(claims["C1"], "r2bc", "jbc"):
        for t in tasks:
            pair(claims["C1"], t, "r2bc", "jbc", ("R2BC", "JBC"), NON_INFERIORITY)
    for baseline, name in ONLINE_BASELINES:
        if {"r2bc", baseline} <= methods:
            for t in tasks:
                pair(claims["C2"], t, "r2bc", baseline, ("R2BC", name), NON_INFERIORITY)
                pair(claims["C2s"], t, "r2bc", baseline, ("R2BC", name), EQUIVALENCE)
    for key in ("C2", "C2s"):
        if not claims[key].comparisons:
            claims[key].needs = "needs r2bc and dagger, dart, dec_dagger or dec_dart"
    if needs(claims["C3"], "r2bc", "jbc"):
        for t in tasks:
            pair(claims["C3"], t, "r2bc", "jbc", ("R2BC", "JBC"), SUPERIORITY, value="loss_gap")
    _offline_reliability(claims["C4"], final, tasks, methods, still)
    if needs(claims["C5"], "r2bc", "central_r2bc"):
        for t in [t for t in tasks if paper_task(t) == "transport"]:
            pair(claims["C5"], t, "r2bc", "central_r2bc", ("R2BC", "centralized"), SUPERIORITY)
        if not claims["C5"].comparisons:
            claims["C5"].needs = "needs transport"
    if needs(claims["C6"], "dec_jbc", "jbc"):
        for t in tasks:
            if paper_task(t) in ("balance", "transport"):
                pair(claims["C6"], t, "dec_jbc", "jbc", ("Dec-JBC", "JBC"), SUPERIORITY)
            elif paper_task(t) in ("navigation", "buzz_wire"):
                pair(claims["C6"], t, "dec_jbc", "jbc", ("Dec-JBC", "JBC"), EQUIVALENCE)
        if not claims["C6"].comparisons:
            claims["C6"].needs = "needs one of the paper's four tasks"
    _decide(list(claims.values()))
    return list(claims.values())


def _offline_reliability(claim: Claim, final, tasks, methods, still) -> None:
    """C4 over the tasks that can tell methods apart (a saturated task's runs say nothing of reliability)."""
    open_tasks = [t for t in tasks if not saturation(t, still)]
    for variant in ("offline_noop", "offline_random"):
        if variant not in methods or "r2bc" not in methods:
            continue
        if not open_tasks:
            claim.comparisons.append(Comparison(variant, "every task saturated", math.nan, math.nan, "",
                                                saturated="standing still scores ≥ 0.8 on every task"))
            continue
        ours = [_scores(final, t, "r2bc") for t in open_tasks]
        theirs = [_scores(final, t, variant) for t in open_tasks]
        if not all(len(a) and len(b) for a, b in zip(ours, theirs)):
            continue
        d = iqm_difference(ours, theirs)
        spreads = [(brown_forsythe_p(a, b), t, b.std(ddof=1) / max(a.std(ddof=1), 1e-12))
                   for t, a, b in zip(open_tasks, ours, theirs) if b.std(ddof=1) > a.std(ddof=1)]
        best = min(spreads, default=(math.nan, "", math.nan))
        tested = [d["p_le_0"]] + [p for p, _, _ in spreads if p == p]
        left_out = [t for t in tasks if t not in open_tasks]
        claim.comparisons.append(Comparison(  # either test may show it: Bonferroni over the tests it makes
            variant, f"IQM R2BC - {variant} = {d['diff']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]"
            + (f" (without saturated {', '.join(left_out)})" if left_out else ""),
            min(1.0, len(tested) * min(tested)), d["p_ge_0"],
            f"spread ratio {best[2]:.2f} on {best[1]}" if best[1] else "its spread nowhere larger",
            "" if all(_enough(a, b) for a, b in zip(ours, theirs)) else "too few seeds"))
    if not claim.comparisons:
        claim.needs = "needs offline_noop or offline_random on every task"


def _decide(claims: list[Claim]) -> None:
    """Holm over the report's tested comparisons — each one's smaller p, a directional decision (Shaffer 1980:
    Holm with the direction read from the test that is significant) — then each comparison's outcome. A
    non-inferiority that holds is tested for superiority next, at its own Holm step (a fixed sequence)."""
    comparisons = [c for claim in claims for c in claim.comparisons if c.tested]
    raw = [min(c.for_p, c.against_p) for c in comparisons]
    adjusted = holm(raw)
    order = np.argsort(np.where(np.isnan(raw), np.inf, raw), kind="stable")
    step = {int(i): len([p for p in raw if p == p]) - rank for rank, i in enumerate(order)}
    for i, (c, p) in enumerate(zip(comparisons, adjusted)):
        holds = c.for_p <= c.against_p
        c.adj_for, c.adj_against = (p, math.nan) if holds else (math.nan, p)
        c.outcome = ("holds" if holds else "fails") if p < ALPHA else "inconclusive"
        if c.outcome == "holds" and c.better_p == c.better_p:
            c.better_p = min(1.0, max(p, step[i] * c.better_p))
            if c.better_p < ALPHA:
                c.outcome = "better"
    for claim in claims:
        for c in claim.comparisons:
            c.outcome = "saturated" if c.saturated else (c.outcome or "inconclusive")
