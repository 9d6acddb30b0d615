"""``r2bc study report DIR``: the study's tables, paired comparisons, questionnaires, figures and power.

Outcomes per participant and condition: the team's normalized score after the condition (its last refit on the
50 evaluation episodes), the person-minutes taught, and raw TLX. Conditions are compared within participants:
Wilcoxon signed-rank on the paired values (two-sided), the matched-pairs rank-biserial correlation as its
effect size, Holm over the family (the score, RTLX and the six subscales); with more than two conditions every
pair. Order effects: the paired difference compared between the groups that taught in one order and the other
(Mann-Whitney). Power: for each effect the plan states (Cohen's d_z), studies of n participants simulated
with normal paired differences of that size, the share whose Wilcoxon test is under the report's own level —
α over the size of its Holm family, the level the first (smallest) p must reach — against n. The observed
differences are not the effect: an effect taken from the data it is tested on overstates power.
"""

from __future__ import annotations

import math
from itertools import combinations
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats as st

from r2bc.session import Session
from r2bc.stats import holm
from r2bc.storage.files import write_text
from r2bc.studio.study.folder import StudyFolder
from r2bc.studio.timing import LATE_TICK_MS
from r2bc.studio.study.instruments import TLX, raw_tlx, sus_score
from r2bc.tasks import get_task

ALPHA = 0.05
POWER_REPS = 2000
POWER_SIZES = (*range(4, 41, 4), 60, 80, 100, 150, 200)


def tables(study: StudyFolder) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(responses, outcomes, curves) of the study folder."""
    plan = study.plan()
    task = get_task(plan.task if plan.agents is None else f"{plan.task}[agents={plan.agents}]")
    responses = pd.DataFrame(study.responses(), columns=["participant", "condition", "position", "instrument",
                                                          "item", "value", "simulated", "time"])
    outcomes, curves = [], []
    for record in study.participants():
        for position, name in enumerate(record["order"], 1):
            progress = Session.progress_of(study.session_folder(record["id"], name))  # the manifest alone
            if progress is None or not progress["demos"]:  # not taught (a studio started ahead of the step)
                continue
            scores, demos = progress["scores"], progress["demos"]
            tlx = responses[(responses.participant == record["id"]) & (responses.condition == name)
                            & (responses.instrument == "tlx")]
            answers = {r.item: int(r.value) for r in tlx.itertuples()}
            for v, s in sorted(scores.items()):
                score = s["normalized_score"] if s["normalized_score"] is not None else math.nan
                curves.append({"participant": record["id"], "condition": name, "version": v, "demos": s["demos"],
                               "person_minutes": s["demos"] * task.episode_seconds / 60, "normalized_score": score})
            last = scores[max(scores)] if scores else None
            outcomes.append({"participant": record["id"], "condition": name, "position": position,
                             "tick_late_max_ms": progress.get("tick_late_max_ms"),
                             "order": "-".join(record["order"]), "simulated": record.get("simulated", False),
                             "status": record["status"], "demos": demos,
                             "person_minutes": demos * task.episode_seconds / 60,
                             "normalized_score": (last["normalized_score"] if last and last["normalized_score"]
                                                  is not None else math.nan),
                             "rtlx": raw_tlx(answers) if len(answers) == len(TLX) else math.nan,
                             **{f"tlx_{k}": answers.get(k, math.nan) for k, *_ in TLX}})
    curve_columns = ["participant", "condition", "version", "demos", "person_minutes", "normalized_score"]
    return responses, pd.DataFrame(outcomes), pd.DataFrame(curves, columns=curve_columns)


def wide(outcomes: pd.DataFrame, measure: str, conditions: list[str]) -> pd.DataFrame:
    """participant x condition of one measure, with a column for every condition (NaN where nobody taught it
    yet: a study stopped halfway still reports)."""
    if outcomes.empty:
        return pd.DataFrame(columns=conditions, dtype=float)
    return outcomes.pivot(index="participant", columns="condition", values=measure).reindex(columns=conditions)


def num(value: float, spec: str = ".3f") -> str:
    """A number for the report's tables, or – where there is none (a study halfway)."""
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def json_value(value) -> str | float | int:
    """A response's value for responses.csv: numbers and text as they are, anything else as JSON."""
    import json

    if isinstance(value, (dict, list)) or value is None or isinstance(value, bool):
        return json.dumps(value)
    return value


def rank_biserial(d: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of paired differences: (positive - negative rank sums) / total."""
    d = d[d != 0]
    if not len(d):
        return 0.0
    ranks = st.rankdata(np.abs(d))
    return float((ranks[d > 0].sum() - ranks[d < 0].sum()) / ranks.sum())


def paired_tests(outcomes: pd.DataFrame, conditions: list[str]) -> pd.DataFrame:
    measures = ["normalized_score", "rtlx"] + [f"tlx_{k}" for k, *_ in TLX]
    rows = []
    for a, b in combinations(conditions, 2):
        pairs = {m: wide(outcomes, m, conditions)[[a, b]].dropna() for m in measures}
        for m in measures:
            d = (pairs[m][a] - pairs[m][b]).to_numpy(dtype=float)
            p = st.wilcoxon(d).pvalue if len(d) >= 2 and np.any(d != 0) else math.nan
            rows.append({"measure": m, "a": a, "b": b, "n": len(d), "median_a": pairs[m][a].median(),
                         "median_b": pairs[m][b].median(), "median_difference": float(np.median(d)) if len(d) else
                         math.nan, "p": p, "rank_biserial": rank_biserial(d)})
    tests = pd.DataFrame(rows, columns=["measure", "a", "b", "n", "median_a", "median_b", "median_difference", "p",
                                        "rank_biserial"])
    tests["p_holm"] = holm(tests.p.to_numpy())
    return tests


def order_effect(outcomes: pd.DataFrame, a: str, b: str) -> dict:
    """The paired difference a - b of the score, between the participants who taught a first and b first."""
    scores = wide(outcomes, "normalized_score", [a, b])
    first = outcomes[outcomes.position == 1].set_index("participant").condition
    d = (scores[a] - scores[b]).dropna()
    ab, ba = d[first[d.index] == a], d[first[d.index] == b]
    p = st.mannwhitneyu(ab, ba).pvalue if len(ab) and len(ba) else math.nan
    return {"a_first": len(ab), "b_first": len(ba), "median_a_first": ab.median(), "median_b_first": ba.median(),
            "p": p}


def power(effect: float, alpha: float, sizes=POWER_SIZES, reps: int = POWER_REPS, seed: int = 0) -> pd.DataFrame:
    """At each study size n, the share of ``reps`` simulated studies — n paired differences drawn from
    N(effect, 1), ``effect`` a Cohen's d_z — whose two-sided Wilcoxon signed-rank test is under ``alpha`` (the
    normal approximation: all of a size's studies in one vectorized call)."""
    g = np.random.default_rng(seed)
    rows = []
    for n in sizes:
        d = g.normal(effect, 1.0, size=(reps, n))
        p = st.wilcoxon(d, axis=1, method="approx").pvalue
        rows.append({"participants": n, "effect_size": effect, "power": float(np.mean(p < alpha))})
    return pd.DataFrame(rows)


def power_figure(frame: pd.DataFrame, alpha: float, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for effect, g in frame.groupby("effect_size"):
        ax.plot(g.participants, g.power, marker="o", ms=3, label=f"d_z = {effect:g}")
    ax.axhline(0.8, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("participants (each teaches every condition)")
    ax.set_ylabel("power")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"Wilcoxon signed-rank at α = {alpha:.4g} (Holm's first step)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(out / "power.png", dpi=120)
    plt.close(fig)


def figures(outcomes: pd.DataFrame, curves: pd.DataFrame, conditions: list[str], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = dict(zip(conditions, ["#0072B2", "#D55E00", "#009E73", "#CC79A7"]))
    fig, ax = plt.subplots(figsize=(6.4, 4))
    for (pid, name), g in curves.groupby(["participant", "condition"]):
        ax.plot(g.person_minutes, g.normalized_score, color=colors[name], alpha=0.45, lw=1)
    for name in conditions:
        ax.plot([], [], color=colors[name], label=name)
    ax.set_xlabel("person-minutes taught")
    ax.set_ylabel("team's normalized score")
    ax.set_title("each participant's team after each refit")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, (m, label) in zip(axes, [("normalized_score", "normalized score after teaching"),
                                     ("rtlx", "raw TLX (higher: more workload)")]):
        data = [outcomes[outcomes.condition == c][m].dropna() for c in conditions]
        ax.boxplot(data, tick_labels=conditions)
        for i, (c, values) in enumerate(zip(conditions, data), 1):
            ax.scatter(np.full(len(values), i) + np.linspace(-0.08, 0.08, len(values)), values, s=12,
                       color=colors[c], zorder=3)
        for _, row in wide(outcomes, m, conditions).iterrows():  # each participant's pair
            ax.plot(range(1, len(conditions) + 1), [row.get(c) for c in conditions], color="#999", lw=0.6, zorder=1)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(out / "conditions.png", dpi=120)
    plt.close(fig)


def write_report(folder: Path, command: str = "") -> Path:
    study = StudyFolder(folder)
    plan = study.plan()
    out = Path(folder) / "report"
    out.mkdir(parents=True, exist_ok=True)
    responses, outcomes, curves = tables(study)
    if outcomes.empty:
        raise ValueError(f"{folder}: no participant has taught a condition yet")
    responses.assign(value=responses.value.map(json_value)).to_csv(out / "responses.csv", index=False)
    outcomes.to_csv(out / "outcomes.csv", index=False)
    curves.to_csv(out / "curves.csv", index=False)
    conditions = [c.name for c in plan.conditions]
    complete = outcomes.groupby("participant").condition.nunique() == len(conditions)
    paired = outcomes[outcomes.participant.isin(complete[complete].index)]
    tests = paired_tests(paired, conditions)
    simulated = bool(outcomes.simulated.all())
    everyone = study.participants()
    lines = [f"# {plan.title}" + (" (simulated participants)" if simulated else ""), "",
             f"Task {plan.task}; conditions {', '.join(f'{c.name} ({c.mode})' for c in plan.conditions)}; "
             f"{plan.minutes_per_condition:g} person-minutes each; order: {plan.order}. "
             f"{len(everyone)} participants, {int(complete.sum())} with every condition"
             + (f"; made by `{command}`" if command else "") + ".", ""]
    unfinished = [r["id"] for r in everyone if r["status"] not in ("completed", "withdrawn")]
    if unfinished:
        lines += [f"**A partial report**: {len(unfinished)} participant(s) have not finished "
                  f"({', '.join(unfinished)}). Every section below says how many participants it rests on; the "
                  "paired ones use only those with every condition.", ""]
    withdrawals = responses[responses.instrument == "withdrawal"]
    if len(withdrawals):
        lines += ["## Withdrawals", "", "| participant | by | at | condition | reason |", "|---|---|---|---|---|"]
        for r in withdrawals.itertuples():
            v = r.value if isinstance(r.value, dict) else {}
            lines.append(f"| {r.participant} | {v.get('by', '')} | {v.get('at', '')} | "
                         f"{r.condition if isinstance(r.condition, str) else '–'} | {v.get('reason', '') or '–'} |")
        lines += ["", "A withdrawn participant's answers and demonstrations so far are kept; they enter the paired "
                  "comparisons only where they completed every condition.", ""]
    late = outcomes[outcomes.tick_late_max_ms.fillna(0) > LATE_TICK_MS]
    if len(late):
        lines += [f"**Timing**: in {len(late)} condition(s) a tick ran more than {LATE_TICK_MS / 1000:g} s late against "
                  "its deadline (the machine was too loaded; the participant saw the robots stutter): "
                  + ", ".join(f"{r.participant} {r.condition} ({r.tick_late_max_ms / 1000:.1f} s)"
                              for r in late.itertuples()) + ". `outcomes.csv` has each condition's worst "
                  "(`tick_late_max_ms`).", ""]
    if simulated:
        lines += ["**Every answer and demonstration here is simulated** (`r2bc study simulate`): the expert behind "
                  "a simulated person whose traits are drawn per participant, the questionnaires answered by the "
                  "workload model stated in `r2bc/studio/study/simulate.py`. It shows what the study's analysis "
                  "gives and how many people it needs under those assumptions; it says nothing about people.", ""]
    lines += ["## Outcomes per condition (median [IQR] over the participants with every condition)", "",
              "| condition | participants | person-minutes | normalized score | raw TLX |", "|---|---|---|---|---|"]
    q = lambda s: f"{s.median():.3f} [{s.quantile(0.25):.3f}, {s.quantile(0.75):.3f}]" if s.notna().any() else "–"
    for c in conditions:
        g = paired[paired.condition == c]
        minutes = f"{g.person_minutes.median():.1f}" if len(g) else "–"
        lines.append(f"| {c} | {len(g)} | {minutes} | {q(g.normalized_score)} | {q(g.rtlx)} |")
    if len(paired) < len(outcomes):
        lines += ["", "So far, every participant who taught the condition (unpaired):", "",
                  "| condition | participants | normalized score | raw TLX |", "|---|---|---|---|"]
        for c in conditions:
            g = outcomes[outcomes.condition == c]
            lines.append(f"| {c} | {len(g)} | {q(g.normalized_score)} | {q(g.rtlx)} |")
    lines += ["", f"## Paired comparisons (Wilcoxon signed-rank, two-sided; p Holm-adjusted over these {len(tests)}; "
              f"r: matched-pairs rank-biserial)", "",
              "| measure | A | B | n | median A | median B | median A - B | p (Holm) | r |", "|---|---|---|---|---|---|---|---|---|"]
    for t in tests.itertuples():
        lines.append(f"| {t.measure} | {t.a} | {t.b} | {t.n} | {num(t.median_a)} | {num(t.median_b)} | "
                     f"{num(t.median_difference, '+.3f')} | {num(t.p_holm, '.4f')} | "
                     f"{num(t.rank_biserial if t.n else math.nan, '+.2f')} |")
    if len(conditions) == 2:
        o = order_effect(paired, *conditions)
        lines += ["", "## Order", "", f"Score difference {conditions[0]} - {conditions[1]}: median "
                  f"{num(o['median_a_first'], '+.3f')} for the {o['a_first']} who taught {conditions[0]} first, "
                  f"{num(o['median_b_first'], '+.3f')} for the {o['b_first']} who taught {conditions[1]} first "
                  f"(Mann-Whitney p = {num(o['p'])})."]
    sus = responses[responses.instrument == "sus"]
    if len(sus):
        scores = pd.Series({pid: sus_score([int(v) for v in g.sort_values("item").value])
                            for pid, g in sus.groupby("participant") if len(g) == 10})
        lines += ["", "## SUS (the whole studio, after every condition)", "",
                  f"{len(scores)} participants: median {scores.median():.1f} [IQR {scores.quantile(0.25):.1f}, "
                  f"{scores.quantile(0.75):.1f}], mean {scores.mean():.1f} (about 68 is the usual average)."]
    lines += ["", f"## NASA-TLX subscales (mean ± sd over the {paired.participant.nunique()} participants with every "
              "condition)", "", "| subscale | " + " | ".join(conditions) + " |",
              "|---|" + "---|" * len(conditions)]
    for key, name, *_ in TLX:
        lines.append(f"| {name} | " + " | ".join(f"{num(paired[paired.condition == c][f'tlx_{key}'].mean(), '.1f')} ± "
                                                f"{num(paired[paired.condition == c][f'tlx_{key}'].std(), '.1f')}"
                                                for c in conditions) + " |")
    if len(conditions) == 2:
        family = len(tests)
        alpha = ALPHA / family
        lines += ["", "## Power", "", f"For each effect the plan states (Cohen's d_z: the mean paired difference "
                  f"{conditions[0]} - {conditions[1]} over its standard deviation across participants), "
                  f"{POWER_REPS} simulated studies at each size, the share whose Wilcoxon signed-rank test is under "
                  f"α = {ALPHA} / {family} = {alpha:.4g}: this report adjusts its {family} paired tests by Holm, "
                  f"whose first step asks that much of the smallest p, so a study sized here detects the effect "
                  f"whichever measure carries it (`power.csv`, `power.png`). The effects are the plan's, not this "
                  f"study's differences: power from an effect measured on the same data overstates it.", ""]
        frame = pd.concat([power(e, alpha) for e in plan.effect_sizes], ignore_index=True)
        frame.to_csv(out / "power.csv", index=False)
        power_figure(frame, alpha, out)
        for effect, g in frame.groupby("effect_size", sort=False):
            enough = g[g.power >= 0.8]
            lines.append(f"- d_z = {effect:g}: " + (f"**{int(enough.participants.iloc[0])} participants** give 80% "
                         "power" if len(enough) else f"80% power is not reached with {max(POWER_SIZES)} "
                         "participants"))
        for measure, label in (("normalized_score", "the team's score"), ("rtlx", "raw TLX")):
            pairs = wide(paired, measure, conditions)
            d = (pairs[conditions[0]] - pairs[conditions[1]]).dropna().to_numpy(dtype=float)
            if len(d) >= 2 and d.std(ddof=1) > 0:
                lines.append(f"- observed here, for comparison only: {label} d_z = {d.mean() / d.std(ddof=1):+.2f} "
                             f"over {len(d)} participants")
        wide_power = frame.pivot(index="effect_size", columns="participants", values="power")
        lines += ["", "| participants | " + " | ".join(str(n) for n in wide_power.columns) + " |",
                  "|---|" + "---|" * len(wide_power.columns)]
        lines += [f"| power at d_z = {e:g} | " + " | ".join(f"{v:.2f}" for v in row) + " |"
                  for e, row in wide_power.iterrows()]
        lines += ["", "![power](power.png)"]
    figures(outcomes, curves, conditions, out)
    lines += ["", "![learning curves](learning_curves.png)", "", "![conditions](conditions.png)", "",
              "Tables: `responses.csv` (every answer, tidy), `outcomes.csv` (one row per participant and condition, "
              "ready for R or statsmodels, e.g. `mixedlm('normalized_score ~ condition + position', groups="
              "'participant')`), `curves.csv` (each refit's score against person-minutes); `../meta/schema.json` "
              "describes them."]
    return write_text(out / "report.md", "\n".join(lines) + "\n")
