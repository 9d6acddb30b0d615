"""Learning curves of R2BC under a turn rule or several teachers, measured at every budget point, and the
statistics that compare two of them (the turns and teachers studies: benchmarks/turns.py, benchmarks/teachers.py).

``learning_curve`` advances a schedule (r2bc.turns.NeedSchedule, r2bc.turns.TeacherSchedule) to each point and
scores the policies there on the 50 evaluation episodes with the row a sweep records (r2bc.experiment.scoring:
the normalized score, the loss gap, and the covariate shift of every agent with its noise floor). It is a
generator of r2bc.engine, so several curves run in lockstep, their episodes one VMAS batch.

``compare``: paired by training seed (the same initial states for every rule), the area under the learning
curve (normalized score averaged over the budget points) and the demonstrations needed to reach a fraction of
the expert's score, each rule against a baseline; two-sided paired t-tests for a difference and paired TOST for
parity (within ``AUC_MARGIN`` of normalized score, or one evaluation interval of demonstrations: the finest
difference the curve can show), each family Holm-adjusted over every comparison given, and the paired effect
size d_z = mean difference / its standard deviation. "No difference" is a claim of its own (parity shown);
where neither a difference nor parity is shown the verdict is "inconclusive".
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from r2bc.engine import Collect, Steps
from r2bc.evaluate import Reference, evaluation
from r2bc.experiment.scoring import scored_rows
from r2bc.methods import Context
from r2bc.policies import DECENTRALIZED
from r2bc.stats import holm

AUC_MARGIN = 0.05
"""Normalized score: an AUC difference within +-AUC_MARGIN is parity (the paper study's margin,
r2bc.experiment.claims.MARGIN)."""


def learning_curve(ctx: Context, schedule, points: list[int], ref: Reference, labels: dict) -> Steps:
    """Rows (one per training seed and point, ``labels`` added to each) of ``schedule`` taught up to each of
    ``points``; returns (rows, team, state)."""
    team, state, rows = ctx.new_team(DECENTRALIZED), ctx.start(), []
    for point in points:
        while state.demos < point:
            state = yield from schedule.steps(ctx, state, team, point)
        seeds, roles = evaluation(ctx.task, team.act, len(ctx.seeds), labeller=ctx.expert)
        episodes = yield Collect(seeds, roles, phase="evaluation")
        scores = scored_rows(ctx.task, ctx.seeds, team.act, state.buffer, episodes, ref)
        rows += [{**labels, "seed": seed, "demos": state.demos, **score} for seed, score in zip(ctx.seeds, scores)]
    return rows, team, state


def area_under_curve(curve: pd.DataFrame) -> float:
    """The normalized score averaged over the budget points (one seed's curve, one row per point)."""
    return float(curve.sort_values("demos").normalized_score.mean())


def demos_to_reach(curve: pd.DataFrame, level: float) -> float:
    """The first budget point whose normalized score is at least ``level``; inf where none is."""
    reached = curve[curve.normalized_score >= level].demos
    return float(reached.min()) if len(reached) else math.inf


def per_seed(rows: pd.DataFrame, level: float, by: list[str]) -> pd.DataFrame:
    """Each curve's (``by`` + seed) area under the curve, demonstrations to ``level`` and final score."""
    out = []
    for key, curve in rows.groupby(by + ["seed"], sort=False):
        final = curve[curve.demos == curve.demos.max()]
        out.append({**dict(zip(by + ["seed"], key)), "auc": area_under_curve(curve),
                    "to_level": demos_to_reach(curve, level), "final": float(final.normalized_score.mean()),
                    "final_shift": float(final["shift"].mean()), "final_loss_gap": float(final.loss_gap.mean())})
    return pd.DataFrame(out)


def compare(seeds: pd.DataFrame, arm: str, baseline: str, within: list[str], points_of) -> pd.DataFrame:
    """Every arm of column ``arm`` against ``baseline``, per group of ``within``, paired by seed: the mean
    paired difference in AUC and in demonstrations to the level, ``points_of(group)`` giving the group's
    (budget, evaluation interval) (a curve that never reaches the level counts as one interval past the budget;
    reported as reached by how many seeds); p (two-sided paired t) and p_parity (paired TOST), each Holm over
    every row that is tested (not one where no seed of either arm reaches the level: NaN); d_z and a verdict."""
    from scipy import stats as st

    rows = []
    for key, group in seeds.groupby(within, sort=False):
        key = key if isinstance(key, tuple) else (key,)
        base = group[group[arm] == baseline].set_index("seed")
        budget, every = points_of(dict(zip(within, key)))
        for other in [a for a in group[arm].unique() if a != baseline]:
            mine = group[group[arm] == other].set_index("seed").reindex(base.index)
            for measure in ("auc", "to_level"):
                a = mine[measure].replace(math.inf, budget + every).to_numpy(float)
                b = base[measure].replace(math.inf, budget + every).to_numpy(float)
                d, margin = a - b, AUC_MARGIN if measure == "auc" else float(every)
                p = st.ttest_rel(a, b).pvalue if len(d) > 1 and np.std(d) > 0 else (1.0 if len(d) > 1 else math.nan)
                untested = measure == "to_level" and not np.isfinite(mine[measure]).any() \
                    and not np.isfinite(base[measure]).any()  # no seed reaches it: both censored alike, no test
                rows.append({**dict(zip(within, key)), "rule": other, "against": baseline, "measure": measure,
                             "arm": float(np.mean(a)), "baseline": float(np.mean(b)), "difference": float(d.mean()),
                             "d_z": float(d.mean() / d.std(ddof=1)) if len(d) > 1 and d.std(ddof=1) > 0 else 0.0,
                             "p": math.nan if untested else float(p),
                             "margin": margin, "p_parity": math.nan if untested else _paired_tost(d, margin),
                             "reached": int(np.isfinite(mine[measure]).sum()),
                             "baseline_reached": int(np.isfinite(base[measure]).sum()), "seeds": len(d),
                             "saturated": bool(base.final.mean() >= 0.95 and mine.final.mean() >= 0.95
                                               and measure == "auc" and base.auc.mean() >= 0.9)})
    table = pd.DataFrame(rows)
    if len(table):
        table["p_holm"] = holm(table.p.to_numpy())
        table["p_parity_holm"] = holm(table.p_parity.to_numpy())
        table["verdict"] = [_verdict(r) for r in table.itertuples()]
    return table


def shown_p(p: float) -> str:
    """A p-value as the summaries print it; "–" where no test was made."""
    return "–" if math.isnan(p) else f"{p:.3g}"


def _paired_tost(d: np.ndarray, margin: float) -> float:
    """Parity of paired differences ``d`` within +-margin: the larger p of two one-sided one-sample t-tests."""
    from scipy import stats as st

    if len(d) < 2:
        return math.nan
    if np.std(d) == 0:  # every seed the same difference: parity exactly when it lies inside the margin
        return 0.0 if abs(d[0]) < margin else 1.0
    return float(max(st.ttest_1samp(d, -margin, alternative="greater").pvalue,
                     st.ttest_1samp(d, margin, alternative="less").pvalue))


def _verdict(row) -> str:
    if row.measure == "to_level" and row.reached == 0 and row.baseline_reached == 0:
        return "neither reaches it"
    if row.p_holm < 0.05:
        better = row.difference > 0 if row.measure == "auc" else row.difference < 0
        return "helps" if better else "hurts"
    if row.saturated:
        return "saturated"
    return "no difference" if row.p_parity_holm < 0.05 else "inconclusive"
