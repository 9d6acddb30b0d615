"""What a reaction delay costs each method: R2BC, JBC and decentralized JBC taught by a simulated person who
reacts late (no stick noise, full attention), on navigation and transport.

    python benchmarks/reaction_delay.py [--tasks navigation transport] [--delays 0 0.05 0.1 0.2 0.3]
                                        [--seeds 10] [--budget 72] [--jobs 2] [--out results/reaction-delay]

1. ``r2bc train --task T --method r2bc jbc dec_jbc --budget B --eval-every B --seeds S --reaction-delay D`` for
   each task and delay (a run folder each, which resumes: rerun the same command after an interruption).
2. The measurement behind the explanation: how wrong the demonstrations are. For every method's final buffer,
   the mean squared difference (in stick units, [-1, 1] per axis) between each recorded label and what the
   undelayed expert does in that very state: the label error a delay puts into what each method learns from.
   Beside it, each method's mean squared distance between its learned policies and the expert on the states
   its own team visits (the report's test loss).
3. ``summary.md``: score (mean ± sd over seeds, the paper's 50 episodes and the 200 held-out ones) by delay; R2BC
   minus each joint method with a two-sided Welch p, Holm-adjusted over the whole family, and Hedges' g; the
   label errors; ``reaction_delay.png``: score and label error against delay.
4. The mild simulated person of the N-scaling study taken apart (navigation): stick noise 0.05 alone, and with a
   0.1 s delay, beside the 0.1 s delay alone of step 1 (``--no-mild`` leaves it out).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import pandas as pd

METHODS = ("r2bc", "jbc", "dec_jbc")
NAMES = {"r2bc": "R2BC", "jbc": "JBC", "dec_jbc": "Dec-JBC"}


MILD = {"stick noise 0.05 alone": (0.0, 0.05), "0.1 s delay and stick noise 0.05": (0.1, 0.05)}


def unit(task: str, delay: float, args, out: Path, noise: float = 0.0, budget: int = 0, methods=METHODS) -> Path:
    budget = budget or args.budget
    folder = out / (f"{task}-delay{delay:g}" + (f"-noise{noise:g}" if noise else "") +
                    (f"-budget{budget}" if budget != args.budget else ""))
    command = [sys.executable, "-m", "r2bc.cli", "train", "--task", task, "--method", *methods, "--budget",
               str(budget), "--eval-every", str(budget), "--seeds", str(args.seeds), "--reaction-delay",
               f"{delay:g}", "--stick-noise", f"{noise:g}", "--out", str(folder)]
    print("$ r2bc " + " ".join(command[3:]), flush=True)
    done = subprocess.run(command, stdout=subprocess.DEVNULL)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command[3:])} failed ({done.returncode})")
    return folder


def label_errors(folder: Path, task_name: str) -> dict:
    """Each method's mean squared label error against the undelayed expert, over its final buffer's steps."""
    import torch

    from r2bc.experts import load_expert
    from r2bc.tasks import get_task, observation_size

    task = get_task(task_name)
    expert = load_expert(task, obs_dim=observation_size(task))
    out = {}
    for method in METHODS:
        buffers = torch.load(folder / method / "buffers.pt", weights_only=True)["buffers"]
        total, steps = 0.0, 0
        for part in buffers.values():
            with torch.no_grad():
                truth = task.to_unit(expert(part["obs"]))
            total += ((task.to_unit(part["label"]) - truth) ** 2).mean(-1).sum().item()
            steps += len(part["obs"])
        out[method] = total / max(steps, 1)
    return out


def summarize(rows: pd.DataFrame, errors: pd.DataFrame, args, minutes: float) -> str:
    from r2bc.stats import hedges_g, holm, welch_p

    final = rows[rows.demos == rows.groupby(["task", "delay", "method"]).demos.transform("max")]
    lines = ["# What a reaction delay costs each method", "",
             f"Made by `python benchmarks/reaction_delay.py --tasks {' '.join(args.tasks)} --delays "
             f"{' '.join(f'{d:g}' for d in args.delays)} --seeds {args.seeds} --budget {args.budget}` in "
             f"{minutes:.0f} min. The simulated person is the task's shipped expert reacting late (no stick noise, "
             f"full attention); {args.budget} demonstrations ({args.budget // 3} per agent), {args.seeds} training "
             f"seeds.", "",
             "## Normalized score at the budget (mean ± sd over seeds; in brackets: on the 200 held-out episodes)",
             "", "| task | delay (s) | " + " | ".join(NAMES[m] for m in METHODS) + " |",
             "|---|---|" + "---|" * len(METHODS)]
    for (task, delay), group in final.groupby(["task", "delay"], sort=False):
        cells = []
        for m in METHODS:
            g = group[group.method == m]
            cells.append(f"{g.normalized_score.mean():.3f} ± {g.normalized_score.std():.3f} "
                         f"({g.heldout_score.mean():.3f})")
        lines.append(f"| {task} | {delay:g} | " + " | ".join(cells) + " |")
    tests = []
    for (task, delay), group in final.groupby(["task", "delay"], sort=False):
        r = group[group.method == "r2bc"].normalized_score.to_numpy()
        for other in ("jbc", "dec_jbc"):
            o = group[group.method == other].normalized_score.to_numpy()
            p = welch_p(r, o, "two-sided")
            tests.append({"task": task, "delay": delay, "versus": other, "difference": r.mean() - o.mean(),
                          "p": p, "g": hedges_g(r, o)})
    tests = pd.DataFrame(tests)
    tests["p_holm"] = holm(tests.p.to_numpy())
    lines += ["", f"## R2BC minus each joint method (two-sided Welch; p Holm-adjusted over these {len(tests)} "
              "comparisons; Hedges' g)", "", "| task | delay (s) | versus | difference | p (Holm) | g |",
              "|---|---|---|---|---|---|"]
    for t in tests.itertuples():
        lines.append(f"| {t.task} | {t.delay:g} | {NAMES[t.versus]} | {t.difference:+.3f} | {t.p_holm:.3f} | "
                     f"{t.g:+.2f} |")
    lines += ["", "## How wrong the demonstrations are", "",
              "Label error: mean squared difference, in stick units, between each recorded label and the undelayed "
              "expert's action in the same state, over every demonstrated step of the final buffers (all seeds). "
              "Test loss: the learned policies against the expert on the states their own team visits in the "
              "evaluation episodes (mean over seeds).", "",
              "| task | delay (s) | " + " | ".join(f"label error {NAMES[m]}" for m in METHODS) + " | " +
              " | ".join(f"test loss {NAMES[m]}" for m in METHODS) + " |", "|---|---|" + "---|" * 2 * len(METHODS)]
    for (task, delay), group in final.groupby(["task", "delay"], sort=False):
        e = errors[(errors.task == task) & (errors.delay == delay)].iloc[0]
        tl = [group[group.method == m].test_loss.mean() for m in METHODS]
        lines.append(f"| {task} | {delay:g} | " + " | ".join(f"{e[m]:.4f}" for m in METHODS) + " | " +
                     " | ".join(f"{x:.4f}" for x in tl) + " |")
    return "\n".join(lines) + "\n"


def equal_labels_table(rows: pd.DataFrame, equal: dict, args) -> str:
    """What each delay costs (score without a delay minus with it), R2BC beside the joint methods at the same
    demonstrations and at the same labelled agent-episodes (a third of the demonstrations: each joint one labels
    every agent)."""
    final = rows[rows.demos == rows.groupby(["task", "delay", "method"]).demos.transform("max")]
    score = lambda t, d, m: final[(final.task == t) & (final.delay == d) & (final.method == m)].normalized_score
    small = {k: v[v.demos == v.groupby("method").demos.transform("max")] for k, v in equal.items()}
    few = lambda t, d, m: small[(t, d)][small[(t, d)].method == m].normalized_score
    lines = ["", "## What a delay costs at the same labelled data", "",
             f"Score without a delay minus the score with it (mean over seeds). R2BC at {args.budget} "
             f"demonstrations labels {args.budget} agent-episodes (one agent each); the joint methods label "
             f"{3 * args.budget} at {args.budget} demonstrations and {args.budget} at {args.budget // 3}.", "",
             f"| task | delay (s) | R2BC ({args.budget}) | JBC ({args.budget}) | Dec-JBC ({args.budget}) | "
             f"JBC ({args.budget // 3}) | Dec-JBC ({args.budget // 3}) |", "|---|---|---|---|---|---|---|"]
    for task in dict.fromkeys(t for t, _ in equal):
        delays = sorted(d for t, d in equal if t == task)
        for d in delays[1:]:
            cells = [score(task, delays[0], m).mean() - score(task, d, m).mean() for m in METHODS]
            cells += [few(task, delays[0], m).mean() - few(task, d, m).mean() for m in ("jbc", "dec_jbc")]
            lines.append(f"| {task} | {d:g} | " + " | ".join(f"{c:+.3f}" for c in cells) + " |")
    return "\n".join(lines) + "\n"


def mild_table(folders: dict, args) -> str:
    """The mild person's two imperfections apart and together: each method's score at the budget."""
    lines = ["", f"## The mild person taken apart (navigation, {args.seeds} seeds, {args.budget} demonstrations)", "",
             "| simulated person | " + " | ".join(NAMES[m] for m in METHODS) + " | R2BC − JBC |",
             "|---|" + "---|" * (len(METHODS) + 1)]
    for name, folder in folders.items():
        table = pd.read_csv(folder / "results.csv")
        table = table[table.demos == table.groupby("method").demos.transform("max")]
        score = {m: table[table.method == m].normalized_score for m in METHODS}
        lines.append(f"| {name} | " + " | ".join(f"{score[m].mean():.3f} ± {score[m].std():.3f}" for m in METHODS)
                     + f" | {score['r2bc'].mean() - score['jbc'].mean():+.3f} |")
    return "\n".join(lines) + "\n"


def figure(final: pd.DataFrame, errors: pd.DataFrame, tasks: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(tasks), figsize=(5 * len(tasks), 7), squeeze=False)
    for col, task in enumerate(tasks):
        for m in METHODS:
            g = final[(final.task == task) & (final.method == m)].groupby("delay").normalized_score
            mean, se = g.mean(), g.std() / np.sqrt(g.count())
            axes[0, col].errorbar(mean.index, mean, yerr=se, marker="o", capsize=3, label=NAMES[m])
            e = errors[errors.task == task].sort_values("delay")
            if m != "dec_jbc":  # JBC and Dec-JBC learn from the same joint demonstrations: one line
                label = "JBC and Dec-JBC (the same demonstrations)" if m == "jbc" else NAMES[m]
                axes[1, col].plot(e.delay, e[m], marker="o", label=label)
        axes[0, col].set(title=task, xlabel="reaction delay (s)", ylabel="normalized score (± s.e.)")
        axes[1, col].set(xlabel="reaction delay (s)", ylabel="label error vs the undelayed expert")
        axes[0, col].legend()
        axes[1, col].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["navigation", "transport"])
    parser.add_argument("--delays", nargs="+", type=float, default=[0.0, 0.05, 0.1, 0.2, 0.3])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--budget", type=int, default=72)
    parser.add_argument("--jobs", type=int, default=2, help="training units side by side")
    parser.add_argument("--out", default="results/reaction-delay")
    parser.add_argument("--no-mild", action="store_true", help="leave out the mild person taken apart (step 4)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    units = [(task, delay) for task in args.tasks for delay in args.delays]
    mild = {} if args.no_mild or "navigation" not in args.tasks else MILD
    folders = {}
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(unit, task, delay, args, out): (task, delay) for task, delay in units}
        futures.update({pool.submit(unit, "navigation", d, args, out, n): name for name, (d, n) in mild.items()})
        # the joint methods with as many labelled agent-episodes as R2BC has: a third of the demonstrations
        futures.update({pool.submit(unit, task, delay, args, out, 0.0, args.budget // 3, ("jbc", "dec_jbc")):
                        ("equal", task, delay) for task, delay in units})
        for future in as_completed(futures):
            folders[futures[future]] = future.result()
    rows, errors = [], []
    for task, delay in units:
        table = pd.read_csv(folders[(task, delay)] / "results.csv")
        rows.append(table.assign(delay=delay))
        name = table.task.iloc[0]
        errors.append({"task": name, "delay": delay, **label_errors(folders[(task, delay)], name)})
    rows, errors = pd.concat(rows, ignore_index=True), pd.DataFrame(errors)
    rows.to_csv(out / "results.csv", index=False)
    errors.to_csv(out / "label_errors.csv", index=False)
    timing = out / "timing.json"  # minutes summed over every call (a rerun only adds what it ran)
    minutes = (json.loads(timing.read_text())["minutes"] if timing.exists() else 0.0) + \
        (time.monotonic() - started) / 60
    timing.write_text(json.dumps({"minutes": round(minutes, 1)}))
    text = summarize(rows, errors, args, minutes)
    text += equal_labels_table(rows, {(t, d): pd.read_csv(folders[("equal", t, d)] / "results.csv")
                                      for t, d in units}, args)
    if mild:
        text += mild_table({"0.1 s delay alone": folders[("navigation", 0.1)],
                            **{name: folders[name] for name in mild}}, args)
    (out / "summary.md").write_text(text)
    final = rows[rows.demos == rows.groupby(["task", "delay", "method"]).demos.transform("max")]
    figure(final, errors, list(dict.fromkeys(rows.task)), out / "reaction_delay.png")
    print((out / "summary.md").read_text())


if __name__ == "__main__":
    main()
