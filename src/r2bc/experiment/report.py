"""The reproduction report: the paper's simulated claims checked one by one against a sweep's results table,
with its figures and tables (``r2bc report``, and the end of ``r2bc sweep``)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from r2bc.experiment.plots import ablation_figure, loss_gap_figure, scores_figure, task_level_figure
from r2bc.experiment.stats import compare_to_baselines, final_rows, summarize, welch_greater
from r2bc.experiment.table import format_table
from r2bc.storage.files import write_text

ALPHA = 0.05
"""One-tailed Welch tests at 5%: "parity" means the baseline is not significantly better."""


def _final(results):
    return final_rows(results)


def _scores(final, task, method, value="normalized_score"):
    return final[(final.task == task) & (final.method == method)][value].to_numpy()


def _not_worse(final, ours, theirs, tasks):
    """Per task: (mean ours, mean theirs, p of theirs > ours, holds = p >= ALPHA)."""
    rows = {}
    for task in tasks:
        a, b = _scores(final, task, ours), _scores(final, task, theirs)
        if len(a) == 0 or len(b) == 0:
            continue
        p = welch_greater(b, a)[1]
        rows[task] = (a.mean(), b.mean(), p, not (p < ALPHA))
    return rows


def check_claims(results) -> list[dict]:
    """The paper's simulated claims C1-C6 (listed in the report), each {claim, holds (True/False/None if untestable), evidence (text)}."""
    final = _final(results)
    tasks = list(dict.fromkeys(results.task))
    methods = set(results.method)
    claims = []

    def add(name, text, per_task, holds):
        evidence = "; ".join(f"{t}: {ev}" for t, ev in per_task.items()) or "no data"
        claims.append({"claim": name, "text": text, "holds": holds if per_task else None, "evidence": evidence})

    def parity(name, text, baselines, on_tasks):
        per_task, ok = {}, True
        for b in baselines:
            if b not in methods:
                continue
            for t, (m, mb, p, holds) in _not_worse(final, "r2bc", b, on_tasks).items():
                per_task[f"{t} vs {b}"] = f"R2BC {m:.3f} vs {mb:.3f} (p[{b} > R2BC] = {p:.3f})"
                ok &= holds
        add(name, text, per_task, ok)

    parity("C1", "R2BC at parity with or better than JBC at the final budget on all four tasks", ["jbc"], tasks)
    parity("C2", "R2BC comparable to DAgger and DART", ["dagger", "dart"], tasks)

    per_task, ok = {}, True
    for t in tasks:
        a, b = _scores(final, t, "r2bc", "loss_gap"), _scores(final, t, "jbc", "loss_gap")
        if len(a) and len(b):
            per_task[t] = f"R2BC gap {a.mean():.4f} vs JBC {b.mean():.4f}"
            ok &= bool(a.mean() < b.mean())
    add("C3", "R2BC's train-test loss gap below JBC's (final budget, every task)", per_task, ok)

    per_task, ok = {}, True
    for variant in ("offline_noop", "offline_random"):
        if variant not in methods:
            continue
        found = []
        for t in tasks:
            a, b = _scores(final, t, "r2bc"), _scores(final, t, variant)
            if len(a) < 2 or len(b) < 2:
                continue
            p = welch_greater(a, b)[1]
            if b.std(ddof=1) > a.std(ddof=1) or p < ALPHA:
                found.append(f"{t} (mean {b.mean():.3f} vs {a.mean():.3f}, std {b.std(ddof=1):.3f} vs "
                             f"{a.std(ddof=1):.3f}, p[R2BC > it] = {p:.3f})")
        per_task[variant] = "less reliable on " + ", ".join(found) if found else "never less reliable"
        ok &= bool(found)
    add("C4", "Offline variants less reliable than R2BC (higher variance, or worse on some task)", per_task, ok)

    per_task = {}
    holds = None
    if "central_r2bc" in methods and "transport" in tasks:
        a, b = _scores(final, "transport", "r2bc"), _scores(final, "transport", "central_r2bc")
        p = welch_greater(a, b)[1]
        per_task["transport"] = f"R2BC {a.mean():.3f} vs centralized {b.mean():.3f} (p[R2BC > centralized] = {p:.3f})"
        holds = bool(p < ALPHA)
    add("C5", "Centralized R2BC worse than R2BC on transport", per_task, holds)

    per_task, ok = {}, True
    for t in ("balance", "transport"):
        if t not in tasks or "dec_jbc" not in methods:
            continue
        a, b = _scores(final, t, "dec_jbc"), _scores(final, t, "jbc")
        p = welch_greater(b, a)[1]
        per_task[t] = f"Dec-JBC {a.mean():.3f} vs JBC {b.mean():.3f} (p[JBC > Dec-JBC] = {p:.3f})"
        ok &= not (p < ALPHA)
    add("C6", "Decentralized JBC at least as good as JBC on balance and transport", per_task, ok)
    return claims


def task_level_table(results) -> list[str]:
    """Markdown rows: per task and method at the final budget, normalized score, success and final distance."""
    final = final_rows(results)
    values = ["normalized_score", "success"] + (["final_distance"] if "final_distance" in final
                                                 and final["final_distance"].notna().any() else [])
    summaries = {v: summarize(final, v).set_index(["task", "method"]) for v in values}
    cell = lambda r: "–" if r["mean"] != r["mean"] else (f"{r['mean']:.3f} ± {r['ci']:.3f}" if r["ci"] == r["ci"]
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
    lines += ["## Claims", "", "| claim | holds | evidence |", "|---|---|---|"]
    for c in check_claims(results):
        verdict = {True: "holds", False: "does not hold", None: "not tested"}[c["holds"]]
        lines.append(f"| {c['claim']}: {c['text']} | **{verdict}** | {c['evidence']} |")
    lines += ["", "## Figures", "", "![scores](figures/scores.png)", "", "![loss gap](figures/loss_gap.png)", "",
              "![ablations](figures/ablations.png)", "", "![task-level figures](figures/task_level.png)", "",
              "## Task-level figures at the final budget", "",
              "The normalized score saturates where any policy that does not fail lands near the expert (buzz "
              "wire: random's collisions set its 0); success rate and the final distance to the goal (VMAS units; "
              "r2bc.tasks.goal_distance) still separate the methods there. Mean ± 99% CI over seeds.", "",
              *task_level_table(results), "", "## Normalized score (mean ± 99% CI over seeds)", ""]
    for task, group in results.groupby("task", sort=False):
        lines += [f"### {task}", "", "```", format_table(group), "```", ""]
    tests = compare_to_baselines(_final(results))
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
