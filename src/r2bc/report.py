"""Tables that people read: the experts beside random and VMAS's heuristic on the 50 evaluation episodes."""

from __future__ import annotations

from r2bc.collect import zero_actor
from r2bc.evaluate import evaluate, random_return
from r2bc.experts import Expert, expert_card
from r2bc.experts.heuristic import heuristic_actor
from r2bc.stats import final_rows, point_column
from r2bc.tasks import Task


def expert_table(task: Task, expert: Expert, checkpoint=None, heuristic: bool = True) -> dict:
    """One row: mean return and success rate of the expert, random actions, standing still (a trivial policy:
    where it is near the expert, the normalized score cannot tell good policies from doing nothing; also
    normalized, ``still_normalized``) and, unless ``heuristic`` is False, VMAS's heuristic. ``checkpoint``: the
    expert's file, whose card says how it was trained."""
    ep = evaluate(task, expert)
    rand_ret, rand_succ = random_return(task)
    still = evaluate(task, zero_actor(task))
    expert_ret, still_ret = ep.returns.mean().item(), still.returns.mean().item()
    row = {"task": task.name, "expert": expert_ret, "expert_std": ep.returns.std().item(),
           "expert_success": ep.success.float().mean().item(), "random": rand_ret, "random_success": rand_succ,
           "still": still_ret, "still_success": still.success.float().mean().item(),
           "still_normalized": (still_ret - rand_ret) / (expert_ret - rand_ret) if expert_ret != rand_ret
           else float("nan"),
           "heuristic": None, "heuristic_success": None, "train_minutes": None}
    heuristic = heuristic_actor(task) if heuristic else None
    if heuristic is not None:
        try:
            h = evaluate(task, heuristic)
            row["heuristic"], row["heuristic_success"] = h.returns.mean().item(), h.success.float().mean().item()
        except ImportError as exc:  # navigation's heuristic needs cvxpylayers
            row["heuristic_note"] = f"needs {exc.name}"
    # a training that continued from an earlier one's best checkpoint carries that one's card: the time behind
    # the shipped checkpoint is each stage's time to its best; the time spent includes what came after
    stage, to_best, spent, frames = expert_card(task, checkpoint), 0.0, 0.0, 0
    while isinstance(stage, dict):
        to_best += stage.get("train_seconds_to_best") or 0.0
        spent += stage.get("train_seconds_total") or 0.0
        frames += stage.get("best_at_frames") or 0
        stage = stage.get("started_from")
    row.update(train_minutes=to_best / 60 or None, train_minutes_spent=spent / 60 or None, frames_to_best=frames)
    return row


def format_expert_rows(rows: list[dict]) -> str:
    """A Markdown table of ``expert_table`` rows."""
    lines = ["| task | expert return | expert success | random return | random success | standing still "
             "(return, normalized) | heuristic return | heuristic success | MAPPO frames to best "
             "| MAPPO minutes to best (spent) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["heuristic"] is None:
            h, hs = (r.get("heuristic_note", "none in VMAS"), "–")
        else:
            h, hs = f"{r['heuristic']:.3f}", f"{r['heuristic_success']:.0%}"
        minutes = f"{r['train_minutes']:.1f} ({r['train_minutes_spent']:.1f})" if r["train_minutes"] else "–"
        frames = f"{r['frames_to_best'] / 1e6:.2f}M" if r["frames_to_best"] else "–"
        lines.append(f"| {r['task']} | {r['expert']:.3f} ± {r['expert_std']:.3f} | {r['expert_success']:.0%} | "
                     f"{r['random']:.3f} | {r['random_success']:.0%} | {r['still']:.3f}, {r['still_normalized']:.2f} | "
                     f"{h} | {hs} | "
                     f"{frames} | {minutes} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------
# The reproduction report: the paper's simulated claims checked one by one against a sweep's results table.

ALPHA = 0.05
"""One-tailed Welch tests at 5%: "parity" means the baseline is not significantly better."""


def _final(results):
    return final_rows(results)


def _scores(final, task, method, value="normalized_score"):
    return final[(final.task == task) & (final.method == method)][value].to_numpy()


def _not_worse(final, ours, theirs, tasks):
    """Per task: (mean ours, mean theirs, p of theirs > ours, holds = p >= ALPHA)."""
    from r2bc.stats import welch_greater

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
    from r2bc.stats import welch_greater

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
    from r2bc.stats import summarize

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
    import json
    from pathlib import Path

    import pandas as pd

    from r2bc.plots import ablation_figure, loss_gap_figure, scores_figure, task_level_figure
    from r2bc.run import format_table
    from r2bc.stats import compare_to_baselines

    folder = Path(folder)
    results = pd.read_csv(folder / "results.csv")
    figures = folder / "figures"
    scores_figure(results, figures / "scores.png")
    loss_gap_figure(results, figures / "loss_gap.png")
    ablation_figure(results, figures / "ablations.png")
    task_level_figure(results, figures / "task_level.png")
    seeds = results.groupby(["task", "method", point_column(results)]).size().max()
    lines = [f"# R2BC reproduction report", "",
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
    out = folder / "report.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True
