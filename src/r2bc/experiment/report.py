"""The reproduction report: the paper's simulated claims checked one by one against a sweep's results table,
with its figures and tables (``r2bc report``, and the end of ``r2bc sweep``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from r2bc.experiment import heldout
from r2bc.experiment.claims import ALPHA, MARGIN, MIN_SEEDS, RULES, check_claims
from r2bc.experiment.plots import ablation_figure, loss_gap_figure, scores_figure, task_level_figure
from r2bc.stats import (aggregate_probability_of_improvement, compare_to_baselines, final_rows, iqm,
                                   stratified_bootstrap, summarize)
from r2bc.experiment.table import format_table
from r2bc.storage.files import write_text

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


def write_report(folder, command: str = "") -> Path:
    """Figures, tables and the claim-by-claim report for a sweep folder (its results.csv)."""
    folder = Path(folder)
    results = pd.read_csv(folder / "results.csv")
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
        lines.append("")
    lines += ["## Claims", "",
              f"Each claim is decided by the rule beside it at the final budget: one-sided tests over training seeds "
              f"at {ALPHA:.0%}, the comparisons of this table adjusted together (Holm-Bonferroni; p shown adjusted), "
              f"parity within ±{MARGIN} of normalized score, an effect size (Hedges' g) beside each. A comparison "
              f"holds when its rule is met, fails when the opposite is shown, and is inconclusive otherwise (always "
              f"with fewer than {MIN_SEEDS} seeds); a claim holds when all its comparisons hold and fails when one "
              f"fails (r2bc.experiment.claims).", "",
              "| claim | rule | verdict | evidence |", "|---|---|---|---|"]
    for c in check_claims(results):
        lines.append(f"| {c.claim}: {c.text} | {RULES[c.claim]} | **{c.verdict}** | {c.evidence} |")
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
              *task_level_table(results), "", "## Normalized score (mean ± 99% CI over seeds)", ""]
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
