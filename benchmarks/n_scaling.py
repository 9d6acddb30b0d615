"""Teams of 2 to 8: R2BC, JBC and decentralized JBC as the team grows, with the expert or with simulated people.

    python benchmarks/n_scaling.py [--tasks navigation balance] [--agents 2 3 4 6 8] [--per-agent 16]
                                   [--seeds 5] [--people none mild strong] [--out results/n-scaling]

For each task and team size N (``navigation[agents=N]``: the named task's settings with N agents):
1. An expert: the shipped one for the paper's N, else ``r2bc expert train --task T --agents N`` (MAPPO, the
   frames ``--expert-frames`` gives; resumed if interrupted), whose card records how long it took.
2. ``r2bc train`` of R2BC, JBC and decentralized JBC to ``--per-agent`` demonstrations per agent (N x that many
   episodes), evaluated every 2 per agent, for each demonstrator level of ``--people``: ``none`` (the expert),
   ``mild`` (0.1 s reaction delay, stick noise 0.05) and ``strong`` (0.25 s, 0.1, and in joint demonstrations
   attention on 2 sticks at a time, shifting every 2 s: one person cannot drive more agents well).
3. ``summary.md``: normalized score at the fixed budget per agent against N, with the labelled agent-steps it
   took, and what a person's time costs to reach 0.8 of the expert (demonstration episodes x episode seconds);
   ``n_scaling.png``: the score against N, one panel per task and demonstrator level.

Every step is a run folder that resumes; rerun the same command after an interruption.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

PEOPLE = {
    "none": [],
    "mild": ["--reaction-delay", "0.1", "--stick-noise", "0.05"],
    "strong": ["--reaction-delay", "0.25", "--stick-noise", "0.1", "--attention", "2", "--attention-period", "2"],
}
METHODS = ("r2bc", "jbc", "dec_jbc")
EXPERT_FRAMES = {"navigation": 600_000, "balance": 2_000_000, "transport": 2_400_000}


def r2bc(*args: str, cwd: Path) -> None:
    print("$ r2bc " + " ".join(args), flush=True)
    done = subprocess.run([sys.executable, "-m", "r2bc.cli", *args], cwd=cwd)
    if done.returncode != 0:
        raise SystemExit(f"r2bc {' '.join(args)} failed ({done.returncode})")


def task_name(task: str, n: int) -> str:
    from r2bc.tasks import get_task

    return get_task(f"{task}[agents={n}]").name


def ensure_expert(task: str, n: int, frames: int, root: Path) -> dict:
    """The expert's card (training time and returns); trains it first where r2bc ships none."""
    from r2bc.experts import expert_card, expert_path
    from r2bc.tasks import get_task

    t = get_task(task_name(task, n))
    path = expert_path(t) if expert_path(t).is_absolute() else root / expert_path(t)
    if not path.exists():
        r2bc("expert", "train", "--task", task, "--agents", str(n), "--frames", str(frames), "--resume", cwd=root)
    return expert_card(t, path)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", nargs="+", default=["navigation", "balance"])
    parser.add_argument("--agents", nargs="+", type=int, default=[2, 3, 4, 6, 8])
    parser.add_argument("--per-agent", type=int, default=16, help="demonstrations per agent at the fixed budget")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--people", nargs="+", default=["none", "strong"], choices=list(PEOPLE))
    parser.add_argument("--expert-frames", nargs="+", default=[], metavar="TASK=FRAMES")
    parser.add_argument("--hidden", nargs="+", default=["64", "64"])
    parser.add_argument("--out", default="results/n-scaling")
    args = parser.parse_args()
    frames = {**EXPERT_FRAMES, **{k: int(v) for k, v in (x.split("=") for x in args.expert_frames)}}
    root = Path.cwd()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    experts, tables = {}, []
    for task in args.tasks:
        for n in args.agents:
            card = ensure_expert(task, n, frames.get(task, 1_200_000), root)
            experts[f"{task} N={n}"] = {"train_minutes": round((card.get("train_seconds_total") or 0) / 60, 1),
                                        "frames": card.get("trained_frames"), "eval_return": card.get("eval_return"),
                                        "random_return": card.get("random_return")}
            for level in args.people:
                run = out / "runs" / f"{task}-n{n}-{level}"
                r2bc("train", "--task", task, "--agents", str(n), "--method", *METHODS,
                     "--budget", str(args.per_agent * n), "--eval-every", str(2 * n), "--seeds", str(args.seeds),
                     "--hidden", *args.hidden, "--demonstrator", "expert", *PEOPLE[level], "--out", str(run),
                     "--quiet", cwd=root)
                table = pd.read_csv(run / "results.csv")
                tables.append(table.assign(base_task=task, agents=n, people=level))
    results = pd.concat(tables, ignore_index=True)
    results.to_csv(out / "results.csv", index=False)
    (out / "experts.json").write_text(json.dumps(experts, indent=2) + "\n")
    write_summary(results, experts, args, out, (time.monotonic() - started) / 60)
    figure(results, out / "n_scaling.png", args.per_agent)


def _at_budget(results: pd.DataFrame, per_agent: int) -> pd.DataFrame:
    """Score at per_agent demonstrations per agent (the last whole round at or below it), mean ± s.e."""
    rows = []
    for (task, n, level, method), g in results.groupby(["base_task", "agents", "people", "method"]):
        at = g[g.eval_point == per_agent * n]
        scores = at.normalized_score
        rows.append({"task": task, "agents": n, "people": level, "method": method, "score": scores.mean(),
                     "se": scores.std(ddof=1) / math.sqrt(len(scores)) if len(scores) > 1 else float("nan"),
                     "labelled_steps": at.labelled_steps.mean(), "demos": at.demos.mean()})
    return pd.DataFrame(rows)


def _to_reach(results: pd.DataFrame, level_score: float = 0.8) -> pd.DataFrame:
    """The fewest demonstrations whose mean score over seeds reaches ``level_score``, and a person's minutes."""
    from r2bc.tasks import get_task

    rows = []
    for (task, n, level, method), g in results.groupby(["base_task", "agents", "people", "method"]):
        curve = g.groupby("demos").normalized_score.mean().sort_index()
        reached = curve[curve >= level_score]
        seconds = get_task(f"{task}[agents={n}]").episode_seconds
        demos = int(reached.index[0]) if len(reached) else None
        rows.append({"task": task, "agents": n, "people": level, "method": method, "demos": demos,
                     "person_minutes": demos * seconds / 60 if demos else None})
    return pd.DataFrame(rows)


def write_summary(results, experts, args, out: Path, minutes: float) -> None:
    at = _at_budget(results, args.per_agent)
    reach = _to_reach(results)
    lines = [f"# Teams of {', '.join(map(str, args.agents))}: R2BC, JBC and decentralized JBC", "",
             f"Normalized score at {args.per_agent} demonstrations per agent (mean ± s.e. over {args.seeds} training "
             "seeds), the labelled agent-steps behind it, and the demonstrations and person-minutes (episodes x "
             "episode seconds) to reach 0.8 of the expert (– : not within the budget).", ""]
    for (task, level), g in at.groupby(["task", "people"], sort=False):
        lines += [f"## {task}, demonstrator: {level}", "",
                  "| N | method | score | labelled agent-steps | demos to 0.8 | person-minutes to 0.8 |",
                  "|---|---|---|---|---|---|"]
        for r in g.sort_values(["agents", "method"]).itertuples():
            hit = reach[(reach.task == task) & (reach.people == level) & (reach.agents == r.agents)
                        & (reach.method == r.method)].iloc[0]
            to = (f"{int(hit.demos)} | {hit.person_minutes:.1f}" if hit.demos == hit.demos and hit.demos is not None
                  else "– | –")
            lines.append(f"| {r.agents} | {r.method} | {r.score:.3f} ± {r.se:.3f} | {r.labelled_steps:,.0f} | {to} |")
        lines.append("")
    lines += ["## Experts", "", "| task | frames | training minutes | return | random |", "|---|---|---|---|---|"]
    for k, e in experts.items():
        lines.append(f"| {k} | {e['frames']} | {e['train_minutes']} | {e['eval_return']:.3f} | "
                     f"{e['random_return']:.3f} |")
    lines += ["", f"Made by `python benchmarks/n_scaling.py --tasks {' '.join(args.tasks)} --agents "
              f"{' '.join(map(str, args.agents))} --per-agent {args.per_agent} --seeds {args.seeds} --people "
              f"{' '.join(args.people)}` in {minutes:.1f} min (expert training included where it ran)."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def figure(results: pd.DataFrame, path: Path, per_agent: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from r2bc.plots import _style

    at = _at_budget(results, per_agent)
    panels = list(at.groupby(["task", "people"], sort=False).groups)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
    for ax, (task, level) in zip(axes[0], panels):
        g = at[(at.task == task) & (at.people == level)]
        for method in METHODS:
            s = g[g.method == method].sort_values("agents")
            label, color, ls = _style(method)
            ax.errorbar(s.agents, s.score, yerr=s.se.fillna(0), fmt=ls, marker="o", color=color, label=label,
                        capsize=3)
        ax.set_title(f"{task}, demonstrator: {level}", fontsize=10)
        ax.set_xlabel("agents N")
        ax.set_xticks(sorted(g.agents.unique()))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"normalized score at {per_agent} demos per agent")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
