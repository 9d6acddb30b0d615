"""Teams of 2 to 8: R2BC, JBC and decentralized JBC as the team grows, with the expert or with simulated people.

    python benchmarks/n_scaling.py [--tasks navigation transport] [--agents 2 3 4 6 8] [--per-agent 24]
                                   [--seeds 3] [--people none mild strong] [--jobs 2] [--out results/n-scaling]

For each task and team size N (``navigation[agents=N]``: the named task's settings with N agents):
1. An expert: the shipped one for the paper's N, else ``r2bc expert train --task T --agents N`` (MAPPO, the
   frames ``--expert-frames`` gives, transport from a clone of VMAS's heuristic as its shipped expert was;
   resumed if interrupted), whose card records how long it took. ``--experts-only`` stops after this step.
2. ``r2bc train`` of R2BC, JBC and decentralized JBC to ``--per-agent`` demonstrations per agent (N x that many
   episodes), evaluated every 2 rounds, for each demonstrator level of ``--people``: ``none`` (the expert),
   ``mild`` (0.1 s reaction delay, stick noise 0.05) and ``strong`` (0.25 s, 0.1, and in joint demonstrations
   attention on 2 sticks at a time, shifting every 2 s: one person cannot drive more agents well).
3. ``summary.md``: normalized score at the fixed budget per agent against N, with the labelled agent-steps it
   took, and what a person's time costs to reach 0.8 of the expert (demonstration episodes x episode seconds);
   ``n_scaling.png``: the score against N, one panel per task and demonstrator level; ``simulated_people.png``:
   R2BC minus JBC against N, a line per demonstrator level.

The units of step 2 run ``--jobs`` at a time, the largest teams first. Every step is a run folder that resumes;
rerun the same command after an interruption.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import pandas as pd

PEOPLE = {
    "none": [],
    "mild": ["--reaction-delay", "0.1", "--stick-noise", "0.05"],
    "strong": ["--reaction-delay", "0.25", "--stick-noise", "0.1", "--attention", "2", "--attention-period", "2"],
}
TITLES = {"none": "the expert", "mild": "simulated person, mild", "strong": "simulated person, strong"}
METHODS = ("r2bc", "jbc", "dec_jbc")


def _ordered(table: pd.DataFrame, tasks: list, levels: list) -> pd.DataFrame:
    """Rows in the command line's order of tasks and demonstrator levels, then by team size."""
    order = {"task": {t: i for i, t in enumerate(tasks)}, "people": {lvl: i for i, lvl in enumerate(levels)}}
    return table.sort_values(["task", "people", "agents"], key=lambda c: c.map(order[c.name]) if c.name in order
                             else c, kind="stable").reset_index(drop=True)


def _p(p: float) -> str:
    return "p<0.001" if p < 0.001 else f"p={p:.3f}" if p < 0.1 else f"p={p:.2f}"
EXPERT_FRAMES = {"navigation": 300_000, "balance": 2_000_000, "transport": 300_000}
# How the shipped expert of each task was trained (its card's settings): transport's MAPPO from scratch stays
# near 0, so its actor starts from a clone of VMAS's heuristic with the actions doubled, at a lower learning rate.
EXPERT_ARGS = {"transport": ["--init-from-heuristic", "--heuristic-gain", "2", "--lr", "1e-4", "--init-std", "0.2"]}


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
    # The card is rewritten at every new best during training, so a card alone does not mean it finished.
    shipped = expert_path(t).is_absolute()
    if not path.exists() or (not shipped and (expert_card(t, path).get("trained_frames") or 0) < frames):
        r2bc("expert", "train", "--task", task, "--agents", str(n), "--frames", str(frames), "--resume",
             *EXPERT_ARGS.get(task, []), cwd=root)
    return expert_card(t, path)


def train_unit(task: str, n: int, level: str, args, root: Path, out: Path) -> float:
    """One task x N x demonstrator level: R2BC, JBC and decentralized JBC, evaluated every 2 rounds; its wall
    seconds (0 when the folder was already complete)."""
    run = out / "runs" / f"{task}-n{n}-{level}"
    if (run / "results.csv").exists():
        return 0.0
    started = time.monotonic()
    r2bc("train", "--task", task, "--agents", str(n), "--method", *METHODS, "--budget", str(args.per_agent * n),
         "--eval-every", str(2 * n), "--seeds", str(args.seeds), "--hidden", *args.hidden, "--demonstrator", "expert",
         *PEOPLE[level], "--out", str(run), "--quiet", cwd=root)
    return time.monotonic() - started


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", nargs="+", default=["navigation", "transport"])
    parser.add_argument("--agents", nargs="+", type=int, default=[2, 3, 4, 6, 8])
    parser.add_argument("--per-agent", type=int, default=24,
                        help="demonstrations per agent at the fixed budget")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--people", nargs="+", default=["none", "mild", "strong"], choices=list(PEOPLE))
    parser.add_argument("--expert-frames", nargs="+", default=[], metavar="TASK=FRAMES")
    parser.add_argument("--hidden", nargs="+", default=["64", "64"])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="training units run side by side (default: one per core)")
    parser.add_argument("--out", default="results/n-scaling")
    parser.add_argument("--experts-only", action="store_true",
                        help="train the missing experts and stop (e.g. one process per task, side by side)")
    parser.add_argument("--summary-only", action="store_true",
                        help="write summary.md and the figures again from --out's results.csv and experts.json")
    args = parser.parse_args()
    if args.summary_only:
        out = Path(args.out)
        results = pd.read_csv(out / "results.csv")
        timing = {f.stem: json.loads(f.read_text())["wall_seconds"] for f in sorted((out / "timing").glob("*.json"))}
        write_summary(results, json.loads((out / "experts.json").read_text()), args, out, 0.0, timing)
        figure(results, out / "n_scaling.png", args.per_agent)
        people_figure(results, out / "simulated_people.png", args.per_agent)
        return
    frames = {**EXPERT_FRAMES, **{k: int(v) for k, v in (x.split("=") for x in args.expert_frames)}}
    root = Path.cwd()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    experts = {}
    for task in args.tasks:  # one after another: MAPPO uses both cores' worth of VMAS batching on its own
        for n in args.agents:
            card = ensure_expert(task, n, frames.get(task, 1_200_000), root)
            experts[f"{task} N={n}"] = {"train_minutes": round((card.get("train_seconds_total") or 0) / 60, 1),
                                        "frames": card.get("trained_frames"), "eval_return": card.get("eval_return"),
                                        "random_return": card.get("random_return"),
                                        "started_from": "VMAS heuristic clone" if card.get("settings", {}).get(
                                            "init_from_heuristic") else "scratch"}
    if args.experts_only:
        return
    # The largest teams first, so that the last units to finish are short ones (both cores stay busy).
    units = sorted(((t, n, lvl) for t in args.tasks for n in args.agents for lvl in args.people),
                   key=lambda u: (-u[1], u[0] != "transport"))
    timing_dir = out / "timing"  # a file per unit: several invocations may run units side by side
    timing_dir.mkdir(exist_ok=True)
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(train_unit, *unit, args, root, out): unit for unit in units}
        for i, future in enumerate(as_completed(futures), 1):
            task, n, level = futures[future]
            seconds = future.result()
            key = f"{task}-n{n}-{level}"
            if seconds:
                (timing_dir / f"{key}.json").write_text(json.dumps({"wall_seconds": round(seconds, 1)}) + "\n")
            print(f"[{i}/{len(units)}] {key}: " + (f"{seconds / 60:.1f} min" if seconds else "already done"),
                  flush=True)
    timing = {f.stem: json.loads(f.read_text())["wall_seconds"] for f in sorted(timing_dir.glob("*.json"))}
    results = pd.concat([pd.read_csv(out / "runs" / f"{t}-n{n}-{lvl}" / "results.csv").assign(
        base_task=t, agents=n, people=lvl) for t in args.tasks for n in args.agents for lvl in args.people],
        ignore_index=True)  # in the command line's order: the figures' rows and columns follow it
    results.to_csv(out / "results.csv", index=False)
    (out / "experts.json").write_text(json.dumps(experts, indent=2) + "\n")
    write_summary(results, experts, args, out, (time.monotonic() - started) / 60, timing)
    figure(results, out / "n_scaling.png", args.per_agent)
    people_figure(results, out / "simulated_people.png", args.per_agent)


def _at_budget(results: pd.DataFrame, per_agent: int) -> pd.DataFrame:
    """Score at per_agent demonstrations per agent (the last whole round at or below it), mean ± s.e."""
    rows = []
    for (task, n, level, method), g in results.groupby(["base_task", "agents", "people", "method"]):
        at = g[g.eval_point == per_agent * n]
        scores = at.normalized_score
        rows.append({"task": task, "agents": n, "people": level, "method": method, "score": scores.mean(),
                     "seeds": len(scores),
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


#: The decision rule for every R2BC-versus-joint comparison: a two-sided Welch test, Holm-adjusted over the whole
#: family (tasks x N x demonstrators x both joint methods), at this level.
ALPHA = 0.05


def _gaps(results: pd.DataFrame, per_agent: int) -> pd.DataFrame:
    """R2BC minus JBC and minus decentralized JBC at the fixed budget: the difference, a two-sided Welch p
    Holm-adjusted over the whole family, Hedges' g, and the verdict at ALPHA (higher, lower, or no difference
    shown)."""
    from r2bc.stats import hedges_g, holm, welch_p

    rows = []
    for (task, n, level), g in results.groupby(["base_task", "agents", "people"]):
        at = g[g.eval_point == per_agent * n]
        r2 = at[at.method == "r2bc"].normalized_score.to_numpy()
        for other in ("jbc", "dec_jbc"):
            o = at[at.method == other].normalized_score.to_numpy()
            rows.append({"task": task, "agents": n, "people": level, "versus": other, "gap": r2.mean() - o.mean(),
                         "p": welch_p(r2, o, "two-sided"), "g": hedges_g(r2, o), "seeds": min(len(r2), len(o))})
    gaps = pd.DataFrame(rows)
    gaps["p_holm"] = holm(gaps.p.to_numpy())
    gaps["verdict"] = ["higher" if p < ALPHA and d > 0 else "lower" if p < ALPHA else "no difference shown"
                       for p, d in zip(gaps.p_holm, gaps.gap)]
    return gaps


def write_summary(results, experts, args, out: Path, minutes: float, timing: dict) -> None:
    at = _ordered(_at_budget(results, args.per_agent), args.tasks, args.people)
    reach = _to_reach(results)
    gaps = _ordered(_gaps(results, args.per_agent), args.tasks, args.people)
    lines = [f"# Teams of {', '.join(map(str, args.agents))}: R2BC, JBC and decentralized JBC", "",
             f"Normalized score at {args.per_agent} demonstrations per agent (N x {args.per_agent} episodes: the "
             f"same person-time for every method; mean ± s.e. over {int(at.seeds.min())} training seeds), the labelled "
             "agent-steps behind it (an R2BC episode labels one agent, a JBC episode all N), and the demonstrations "
             "and person-minutes (episodes x episode seconds) to reach 0.8 of the expert (– : not within the "
             "budget). Demonstrators: " + "; ".join(f"{lvl} ({' '.join(PEOPLE[lvl]) or 'the expert itself'})"
                                                      for lvl in args.people) + ".", ""]
    for (task, level), g in at.groupby(["task", "people"], sort=False):
        lines += [f"## {task}, demonstrator: {TITLES[level]}", "",
                  "| N | method | score | episodes | labelled agent-steps | demos to 0.8 | person-minutes to 0.8 |",
                  "|---|---|---|---|---|---|---|"]
        for r in g.sort_values(["agents", "method"]).itertuples():
            hit = reach[(reach.task == task) & (reach.people == level) & (reach.agents == r.agents)
                        & (reach.method == r.method)].iloc[0]
            to = f"{int(hit.demos)} | {hit.person_minutes:.1f}" if pd.notna(hit.demos) else "– | –"
            lines.append(f"| {r.agents} | {r.method} | {r.score:.3f} ± {r.se:.3f} | {r.demos:.0f} | "
                         f"{r.labelled_steps:,.0f} | {to} |")
        lines.append("")
    counts = gaps.verdict.value_counts()
    lines += ["## R2BC minus JBC and decentralized JBC at the fixed budget", "",
              f"Normalized-score difference (R2BC minus the other), its two-sided Welch p Holm-adjusted over all "
              f"{len(gaps)} comparisons of this table, and Hedges' g; over {int(gaps.seeds.min())} training seeds a "
              f"side. Rule: R2BC is higher (or lower) where the adjusted p is under {ALPHA}, marked ▲ (▼); "
              f"elsewhere no difference is shown. This run: {counts.get('higher', 0)} higher, "
              f"{counts.get('lower', 0)} lower, {counts.get('no difference shown', 0)} without a difference shown.",
              "", "| task | demonstrator | versus | " + " | ".join(f"N={n}" for n in args.agents) + " |",
              "|---|---|---|" + "---|" * len(args.agents)]
    mark = {"higher": " ▲", "lower": " ▼", "no difference shown": ""}
    for (task, level, versus), g in gaps.groupby(["task", "people", "versus"], sort=False):
        by_n = {r.agents: f"{r.gap:+.3f} ({_p(r.p_holm)}, g={r.g:+.1f}){mark[r.verdict]}" for r in g.itertuples()}
        lines.append(f"| {task} | {TITLES[level]} | {versus} | " + " | ".join(by_n.get(n, "–") for n in args.agents)
                     + " |")
    lines += ["", "## Experts", "", "| task | started from | frames | training minutes | return | random |",
              "|---|---|---|---|---|---|"]
    for k, e in experts.items():
        lines.append(f"| {k} | {e['started_from']} | {e['frames']} | {e['train_minutes']} | {e['eval_return']:.3f} | "
                     f"{e['random_return']:.3f} |")
    unit_minutes = sum(timing.values()) / 60
    lines += ["", f"Made by `python benchmarks/n_scaling.py --tasks {' '.join(args.tasks)} --agents "
              f"{' '.join(map(str, args.agents))} --per-agent {args.per_agent} --seeds {args.seeds} --people "
              f"{' '.join(args.people)}`: the training units took {unit_minutes:.0f} min of wall time summed over "
              f"units (per unit in timing/; one unit per core at a time on {os.cpu_count()} cores, beside other jobs)."
              + (f" This invocation: {minutes:.1f} min." if minutes >= 0.1 else ""),
              "", "Expert training minutes: MAPPO's wall time to the frames shown, from each expert's card."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def figure(results: pd.DataFrame, path: Path, per_agent: int) -> None:
    """Normalized score at the fixed budget against N: a row per task, a column per demonstrator level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from r2bc.experiment.plots import _style

    at = _at_budget(results, per_agent)
    tasks, levels = list(dict.fromkeys(results.base_task)), list(dict.fromkeys(results.people))
    fig, axes = plt.subplots(len(tasks), len(levels), figsize=(3.8 * len(levels), 3.3 * len(tasks)), squeeze=False,
                             sharey="row")
    for row, task in enumerate(tasks):
        for col, level in enumerate(levels):
            ax, g = axes[row][col], at[(at.task == task) & (at.people == level)]
            for method in METHODS:
                s = g[g.method == method].sort_values("agents")
                label, color, ls = _style(method)
                ax.errorbar(s.agents, s.score, yerr=s.se.fillna(0), fmt=ls, marker="o", color=color, label=label,
                            capsize=3)
            ax.set_title(f"{task}: {TITLES[level]}", fontsize=10)
            ax.set_xticks(sorted(g.agents.unique()))
            ax.grid(alpha=0.3)
            if row == len(tasks) - 1:
                ax.set_xlabel("agents N")
        axes[row][0].set_ylabel(f"normalized score at\n{per_agent} demos per agent")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def people_figure(results: pd.DataFrame, path: Path, per_agent: int) -> None:
    """R2BC minus JBC (top) and minus decentralized JBC (bottom) at the fixed budget against N, a line per
    demonstrator level: does R2BC get more from an imperfect person than the joint methods, and more so as the
    team grows?"""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    at = _at_budget(results, per_agent)
    tasks, levels = list(dict.fromkeys(results.base_task)), list(dict.fromkeys(results.people))
    others = [("jbc", "JBC"), ("dec_jbc", "decentralized JBC")]
    fig, axes = plt.subplots(len(others), len(tasks), figsize=(4.4 * len(tasks), 3.3 * len(others)), squeeze=False,
                             sharex=True)
    shades = plt.cm.Reds([0.35 + 0.6 * i / max(1, len(levels) - 1) for i in range(len(levels))])
    for row, (other, name) in enumerate(others):
        for ax, task in zip(axes[row], tasks):
            for level, shade in zip(levels, shades):
                g = at[(at.task == task) & (at.people == level)]
                r2, o = (g[g.method == m].set_index("agents").sort_index() for m in ("r2bc", other))
                ax.errorbar(r2.index, r2.score - o.score, yerr=(r2.se ** 2 + o.se ** 2) ** 0.5, marker="o",
                            color=shade, label=TITLES[level], capsize=3)
            ax.axhline(0, color="k", lw=0.8)
            ax.set_title(f"{task}: R2BC minus {name}", fontsize=10)
            ax.set_xticks(sorted(at.agents.unique()))
            ax.grid(alpha=0.3)
            if row == len(others) - 1:
                ax.set_xlabel("agents N")
        axes[row][0].set_ylabel(f"difference in normalized score\nat {per_agent} demos per agent")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
