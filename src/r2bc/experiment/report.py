"""The reproduction report: the paper's simulated claims checked one by one against a sweep's results table,
with its figures and tables (``r2bc report``, and the end of ``r2bc sweep``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from r2bc.experiment import heldout
from r2bc.experiment.claims import ALPHA, MARGIN, MIN_SEEDS, SATURATED, check_claims, headroom, paper_task
from r2bc.experiment.covariate import shift_section
from r2bc.experiment.plots import ablation_figure, loss_gap_figure, scores_figure, task_level_figure
from r2bc.experiment.run import RUN_FOLDER
from r2bc.stats import (aggregate_probability_of_improvement, compare_to_baselines, final_rows, holm, iqm,
                        stratified_bootstrap, summarize, welch_p)
from r2bc.experiment.table import format_table
from r2bc.storage.files import read_marker, write_text

def aggregates(results) -> list[str]:
    """Markdown: each method's IQM of the normalized score over every task's runs at the final budget, with its
    95% stratified bootstrap interval, and R2BC's average probability of improvement over it (rliable's)."""
    final = final_rows(results)
    tasks = list(dict.fromkeys(final.task))
    per = {m: [final[(final.task == t) & (final.method == m)].normalized_score.to_numpy(float) for t in tasks]
           for m in dict.fromkeys(final.method)}
    per = {m: v for m, v in per.items() if all(len(x) for x in v)}
    if "r2bc" not in per:
        return []
    lines = ["| method | IQM (95% stratified bootstrap) | P(R2BC > it) |", "|---|---|---|"]
    for m, scores in per.items():
        boot = stratified_bootstrap(scores, lambda ts: iqm(np.concatenate(ts)))
        poi = "–" if m == "r2bc" else f"{aggregate_probability_of_improvement(per['r2bc'], scores):.2f}"
        lines.append(f"| {m} | {iqm(np.concatenate(scores)):.3f} [{np.quantile(boot, 0.025):.3f}, "
                     f"{np.quantile(boot, 0.975):.3f}] | {poi} |")
    return lines


def task_level_table(results) -> list[str]:
    """Markdown rows: per task and method at the final budget, normalized score, success and final distance."""
    final = final_rows(results)
    values = ["normalized_score", "success"] + (["final_distance"] if "final_distance" in final
                                                 and final["final_distance"].notna().any() else [])
    summaries = {v: summarize(final, v).set_index(["task", "method"]) for v in values}
    cell = lambda r: "n/a" if r["mean"] != r["mean"] else (f"{r['mean']:.3f} ± {r['ci']:.3f}" if r["ci"] == r["ci"]
                                                         else f"{r['mean']:.3f}")
    lines = ["| task | method | " + " | ".join(v.replace("_", " ") for v in values) + " |",
             "|---|---|" + "---|" * len(values)]
    for key in summaries["success"].index:
        lines.append(f"| {key[0]} | {key[1]} | " + " | ".join(cell(summaries[v].loc[key]) for v in values) + " |")
    return lines


def read_references(folder: Path) -> dict:
    """task -> the reference.json of each task's run folder in a sweep folder (random, expert, standing still),
    by the task its config.json names (a folder's name is the task's slug: ``transport_horizon=500``)."""
    out = {}
    for p in sorted(Path(folder).glob("*/reference.json")):
        run = p.parent
        task = read_marker(run, RUN_FOLDER)["config"]["task"] if (run / RUN_FOLDER.marker).exists() else run.name
        out[task] = json.loads(p.read_text())
    return out


def headroom_lines(references: dict) -> list[str]:
    """Markdown: each task's scale (random 0, the expert 1) and where standing still lands on it."""
    if not references:
        return ["No task's reference.json in this folder: saturation cannot be judged.", ""]
    still = headroom(references)
    lines = ["| task | random return | expert return | expert success | standing still return | standing still, "
             "normalized | |", "|---|---|---|---|---|---|---|"]
    for task, ref in references.items():
        s = still.get(task)
        flag = ["**saturated**: every comparison on it is left out"] if s is not None and s >= SATURATED else []
        if ref.get("expert_success") == 0:
            flag.append("the expert finishes no episode within the horizon: its scores measure partial progress")
        lines.append(f"| {task} | {ref['random_return']:.3f} | {ref['expert_return']:.3f} | "
                     f"{ref.get('expert_success', math.nan):.2f} | "
                     f"{'–' if ref.get('still_return') is None else format(ref['still_return'], '.3f')} | "
                     f"{'–' if s is None else format(s, '.3f')} | {'; '.join(flag)} |")
    return lines + [""]


def task_level_tests(results) -> list[str]:
    """Markdown: R2BC against each method per task on success and final distance (two-sided Welch, Holm over
    this table): the task's own measures beside the normalized score."""
    final = final_rows(results)
    values = [v for v in ("success", "final_distance") if v in final and final[v].notna().any()]
    rows = []
    for task in dict.fromkeys(final.task):
        ours = final[(final.task == task) & (final.method == "r2bc")]
        for method in dict.fromkeys(final.method):
            theirs = final[(final.task == task) & (final.method == method)]
            if method == "r2bc" or ours.empty or theirs.empty:
                continue
            for v in values:
                a, b = ours[v].to_numpy(float), theirs[v].to_numpy(float)
                a, b = a[np.isfinite(a)], b[np.isfinite(b)]
                if len(a) >= MIN_SEEDS and len(b) >= MIN_SEEDS:
                    rows.append([task, method, v, a.mean() - b.mean(), welch_p(a, b, "two-sided")])
    if not rows:
        return []
    adjusted = holm([r[-1] for r in rows])
    lines = ["| task | against | measure | R2BC - it | p (Holm) | |", "|---|---|---|---|---|---|"]
    for (task, method, v, d, _), p in zip(rows, adjusted):
        shown = ("R2BC better" if (d > 0) == (v == "success") else "R2BC worse") if p < ALPHA else ""
        lines.append(f"| {task} | {method} | {v.replace('_', ' ')} | {d:+.3f} | {p:.3g} | {shown} |")
    return lines + [""]


ARCHITECTURES = (("jbc", "dec_jbc"), ("dagger", "dec_dagger"), ("dart", "dec_dart"))


def architecture_lines(results) -> list[str]:
    """Markdown: the same demonstrations or corrections learnt by one joint network and by one network per agent
    (JBC, DAgger, DART and their decentralized variants), per task at the final budget: which architecture a
    difference to R2BC rides on. Two-sided Welch over seeds, Holm over this table."""
    final = final_rows(results)
    pairs = [(j, d) for j, d in ARCHITECTURES if {j, d} <= set(final.method)]
    if not pairs:
        return []
    rows = []
    for task in dict.fromkeys(final.task):
        for joint, dec in pairs:
            a = final[(final.task == task) & (final.method == dec)].normalized_score.to_numpy(float)
            b = final[(final.task == task) & (final.method == joint)].normalized_score.to_numpy(float)
            if len(a) >= MIN_SEEDS and len(b) >= MIN_SEEDS:
                rows.append([task, joint, dec, b.mean(), a.mean(), welch_p(a, b, "two-sided")])
    if not rows:
        return []
    r2bc = {t: final[(final.task == t) & (final.method == "r2bc")].normalized_score.mean() for t in final.task.unique()}
    lines = ["| task | data of | joint network | one network per agent | decentralized - joint | p (Holm) | higher | "
             "R2BC |", "|---|---|---|---|---|---|---|---|"]
    for (task, joint, dec, mj, md, _), p in zip(rows, holm([r[-1] for r in rows])):
        higher = ("decentralized" if md > mj else "joint") if p < ALPHA else "neither shown"
        lines.append(f"| {task} | {joint} | {mj:.3f} | {md:.3f} | {md - mj:+.3f} | {p:.3g} | {higher} | "
                     f"{r2bc.get(task, math.nan):.3f} |")
    return lines + [""]


def agreement_lines(claims, theirs, where: str) -> list[str]:
    """Each comparison of ``claims`` beside the same comparison in ``theirs`` (another sweep's claims: the same
    paper task at another horizon, say), and whether the two say the same."""
    def key(claim, comparison):
        task, _, rest = comparison.label.partition(" vs ")
        return claim.claim, paper_task(task), rest

    other = {key(c, x): x for c in theirs for x in c.comparisons}
    rows = [(key(c, x), x, other[key(c, x)]) for c in claims for x in c.comparisons if key(c, x) in other]
    if not rows:
        return [f"No comparison of this sweep is in {where} (no paper task in common)."]
    lines = [f"| claim | comparison | here | in {where} | |", "|---|---|---|---|---|"]
    for (claim, task, rest), ours, them in rows:
        same = ours.outcome == them.outcome or {ours.outcome, them.outcome} <= {"holds", "better"}
        lines.append(f"| {claim} | {task}{' vs ' + rest if rest else ''} | {ours.means} → {ours.outcome} | "
                     f"{them.means} → {them.outcome} | {'agrees' if same else '**disagrees**'} |")
    return lines


def write_report(folder, command: str = "", against=None) -> Path:
    """Figures, tables and the claim-by-claim report for a sweep folder (its results.csv), the covariate shift
    beside the loss gap among them; ``against``: another sweep folder whose verdicts are set beside these,
    comparison by comparison."""
    folder = Path(folder)
    results = pd.read_csv(folder / "results.csv")
    if not command and (folder / "stamp.json").exists():  # rewritten later: the command its stamp names
        command = json.loads((folder / "stamp.json").read_text()).get("command", "")
    figures = folder / "figures"
    scores_figure(results, figures / "scores.png")
    loss_gap_figure(results, figures / "loss_gap.png")
    ablation_figure(results, figures / "ablations.png")
    task_level_figure(results, figures / "task_level.png")
    seeds = results.groupby(["task", "method", "eval_point"]).size().max()
    lines = ["# R2BC reproduction report", "",
             f"Results: `{folder / 'results.csv'}` ({len(results)} rows, {seeds} training seeds, "
             "50 evaluation episodes)." + (f" Made by `{command}`." if command else ""), ""]
    timing_file = folder / "timing.json"
    if timing_file.exists():
        timing = json.loads(timing_file.read_text())
        sweep = timing.pop("sweep", None)
        if sweep is not None:
            lines.append(f"The last `r2bc sweep` call ran {', '.join(sweep['tasks'])} on the {sweep['engine']} engine "
                         f"({sweep['cpus']} CPU{'s' * (sweep['cpus'] > 1)}) in {sweep['wall_seconds'] / 60:.1f} min.")
        else:
            lines.append(f"Wall time: {sum(t.get('wall_seconds', 0) for t in timing.values()) / 60:.1f} min.")
        lines += ["", "| task | wall s (local engine) | core s (ray engine) | collection s | fitting s | evaluation s |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {k} | {v.get('wall_seconds', '–')} | {v.get('core_seconds', '–')} | {v.get('collection', 0)} | "
                  f"{v.get('fitting', 0)} | {v.get('evaluation', 0)} |" for k, v in timing.items()]
        if sweep is not None:  # the tasks ran side by side: the sweep's own wall time, not their sum
            lines.append(f"| the whole sweep ({sweep['engine']}, {sweep['cpus']} CPU{'s' * (sweep['cpus'] > 1)}) | "
                         f"{sweep['wall_seconds']} | – | "
                         "– | – | – |")
        lines.append("")
    references = read_references(folder)
    lines += ["## What each task can tell apart", "",
              f"Standing still on each task's normalized scale (random 0, the expert 1 on the 50 evaluation "
              f"episodes): where it scores {SATURATED} or more, any policy that does not fail lands near the expert "
              f"and the task cannot tell methods apart; a comparison there, or one where both methods score within "
              f"{MARGIN} of 1.0, is marked *saturated* and is no evidence either way.", "",
              *headroom_lines(references)]
    lines += ["## Claims", "",
              f"Each claim beside the paper's sentence and the test that sentence implies, decided at the final "
              f"budget: one-sided tests over training seeds at {ALPHA:.0%}, every tested comparison of this table "
              f"adjusted together (Holm-Bonferroni; p shown adjusted), parity within ±{MARGIN} of normalized score, "
              f"an effect size (Hedges' g) beside each. A comparison holds when its test is met (*better*: a "
              f"non-inferiority also shown superior, tested after it at the same Holm step), fails when the "
              f"opposite is shown, is inconclusive otherwise (always with fewer than {MIN_SEEDS} seeds), and is "
              f"saturated where the task cannot decide it (left out of the family); a claim holds when all its "
              f"tested comparisons hold and fails when one fails (r2bc.experiment.claims).", "",
              "| claim | the paper says | test | verdict | comparisons: holds / better / fails / inconclusive / "
              "saturated |", "|---|---|---|---|---|"]
    claims = check_claims(results, references)
    for c in claims:
        counts = " / ".join(str(sum(x.outcome == o for x in c.comparisons))
                            for o in ("holds", "better", "fails", "inconclusive", "saturated"))
        lines.append(f"| {c.claim}: {c.text} | \"{c.paper.says}\" ({c.paper.where}) | {c.paper.short} | "
                     f"**{c.verdict}** | {counts if c.comparisons else c.needs} |")
    lines += ["", "Each comparison, with its means, effect size and adjusted p:", "",
              "| claim | test | verdict | evidence |", "|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.claim} | {c.paper.test} | **{c.verdict}** | {c.evidence} |")
    if against is not None:
        against = Path(against)
        theirs = check_claims(pd.read_csv(against / "results.csv"), read_references(against))
        lines += ["", f"## Against `{against}`", "",
                  f"Each comparison beside the same one (the same paper task, claim and baseline) in `{against}`: "
                  f"*disagrees* where one says holds or better and the other fails, is inconclusive or saturated.",
                  "", *agreement_lines(claims, theirs, f"`{against}`")]
    architectures = architecture_lines(results)
    if architectures:
        lines += ["", "## One joint network or one per agent, on the same data", "",
                  "JBC, DAgger and DART each learnt twice from the same demonstrations or oracle corrections: by one "
                  "joint network over the full state and by one network per agent over its own observation (the "
                  "paper names the corrections, not the network). Where the two differ, a difference between R2BC "
                  "and the method rides on the architecture, not on online or offline data. Final budget, mean "
                  "over seeds, two-sided Welch, Holm over this table.", "", *architectures]
    lines += shift_section(results, figures)
    lines += ["", "## Aggregates over the four tasks (rliable)", "",
              "Interquartile mean of the normalized score over every task's training seeds at the final budget; the "
              "interval resamples the seeds within each task (stratified bootstrap, 2000 resamples); P(R2BC > it): "
              "the probability that a run of R2BC scores above a run of the method, averaged over tasks.", "",
              *aggregates(results), ""]
    episodes = folder / heldout.FILE
    lines += (heldout.report_lines(pd.read_parquet(episodes)) if episodes.exists() else
              ["## The paper's 50 episodes and 200 held-out ones", "", "This results folder holds no held-out "
               "episodes (a sweep before r2bc 0.4.1 kept none): rerun the sweep into a new folder for them.", ""])
    lines += ["## Figures", "", "![scores](figures/scores.png)", "", "![loss gap](figures/loss_gap.png)", "",
              "![ablations](figures/ablations.png)", "", "![task-level figures](figures/task_level.png)", "",
              "## Task-level figures at the final budget", "",
              "The normalized score saturates where any policy that does not fail lands near the expert (buzz "
              "wire: random's collisions set its 0); success rate and the final distance to the goal (VMAS units; "
              "r2bc.tasks.goal_distance) still separate the methods there. Mean ± 99% CI over seeds.", "",
              *task_level_table(results), "",
              "R2BC against each method on the tasks' own measures (two-sided Welch over seeds, Holm over this "
              "table), beside the claims' normalized score:", "", *task_level_tests(results),
              "## Normalized score (mean ± 99% CI over seeds)", ""]
    for task, group in results.groupby("task", sort=False):
        lines += [f"### {task}", "", "```", format_table(group), "```", ""]
    tests = compare_to_baselines(final_rows(results))
    if not tests.empty:
        lines += ["## R2BC against each baseline at the final budget (one-tailed Welch, P(improvement))", "",
                  tests.to_markdown(index=False, floatfmt=".3f") if _has_tabulate() else tests.to_string(index=False),
                  ""]
    return write_text(folder / "report.md", "\n".join(lines) + "\n")


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True
