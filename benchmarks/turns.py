"""Who to teach next: R2BC's round-robin turns against the uncertainty and weakest rules (r2bc.turns).

    python benchmarks/turns.py [--part tasks agents] [--demonstrators expert person] [--seeds 10]
                               [--per-agent 24] [--out results/turns]

Part ``tasks``: the paper's four tasks at the full profile's budgets and evaluation points. Part ``agents``:
navigation with N = 2, 4, 6, 8 agents, ``--per-agent`` demonstrations per agent (evaluated every third of it).
Each with the expert demonstrating, and with a simulated person (the expert seen 0.25 s late, stick noise 0.1;
the ``weakest`` rule still measures need against the expert: it is the analysis-only upper bound).

For each cell (task, demonstrator) the three rules run in lockstep from the same fresh policies, on the same
training seeds' initial states; every point is scored on the 50 evaluation episodes (r2bc.experiment.curves).
A cell's rows are written when it ends (``cells/<cell>.csv``, with each adaptive choice and its needs in
``cells/<cell>.turns.json``); a rerun skips finished cells, so a killed study resumes at the cell it was in.
``summary.md`` (and ``turns.png``): per cell, the area under the learning curve and the demonstrations to 0.9
of the expert's score, each adaptive rule against round-robin paired by seed, Holm over every comparison; its
first table has a row per cell with each rule's verdicts, the second every comparison.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RULES = ("round-robin", "uncertainty", "weakest")
TASKS = ("navigation", "balance", "buzz_wire", "transport")
AGENTS = (2, 4, 6, 8)
PERSON = {"reaction_delay": 0.25, "stick_noise": 0.1}
LEVEL = 0.9


def cells(parts: list[str], demonstrators: list[str], per_agent: int) -> list[dict]:
    from r2bc.experiment.profiles import PROFILES

    out = []
    for demonstrator in demonstrators:
        if "tasks" in parts:
            for task in TASKS:
                budget, every = PROFILES["full"].budgets[task]
                out.append({"task": task, "demonstrator": demonstrator, "budget": budget, "every": every})
        if "agents" in parts:
            for n in AGENTS:
                out.append({"task": f"navigation[agents={n}]", "demonstrator": demonstrator,
                            "budget": per_agent * n, "every": per_agent * n // 3})
    return out


def cell_name(cell: dict) -> str:
    from r2bc.tasks import get_task, task_slug

    return f"{task_slug(get_task(cell['task']))}-{cell['demonstrator']}"


def run_cell(cell: dict, seeds: int, out: Path) -> None:
    import pandas as pd

    from r2bc.demonstrators import DemonstratorSpec, ExpertDemonstrator, Imperfections
    from r2bc.engine import run_lockstep
    from r2bc.evaluate import cached_reference
    from r2bc.experiment.curves import learning_curve
    from r2bc.experts import expert_path, load_expert
    from r2bc.methods import Context
    from r2bc.tasks import get_task, observation_size
    from r2bc.turns import NeedSchedule

    task = get_task(cell["task"])
    expert = load_expert(task, obs_dim=observation_size(task))
    ref = cached_reference(task, expert, expert_path(task))
    spec = DemonstratorSpec("expert", Imperfections(**PERSON) if cell["demonstrator"] == "person" else Imperfections())
    points = sorted(set(range(cell["every"], cell["budget"] + 1, cell["every"])) | {cell["budget"]})
    curves = []
    for rule in RULES:  # each rule its own demonstrator: a simulated person remembers its episodes
        ctx = Context(task, spec.build(task, expert), list(range(seeds)), budget=cell["budget"],
                      expert=ExpertDemonstrator(expert))
        curves.append(learning_curve(ctx, NeedSchedule(ctx, rule), points, ref,
                                     {"task": task.name, "demonstrator": cell["demonstrator"], "rule": rule}))
    results = run_lockstep(task, curves)
    rows = [row for rows, _, _ in results for row in rows]
    name = cell_name(cell)
    choices = {rule: (state.turns or {}).get("log", []) for rule, (_, _, state) in zip(RULES, results)}
    (out / "cells" / f"{name}.turns.json").write_text(json.dumps(choices))
    pd.DataFrame(rows).to_csv(out / "cells" / f"{name}.csv", index=False)  # last: the cell is done


def summarize(out: Path, all_cells: list[dict], seeds: int, minutes: float, command: str) -> str:
    import pandas as pd

    from r2bc.experiment.curves import compare, per_seed, shown_p

    rows = pd.concat([pd.read_csv(out / "cells" / f"{cell_name(c)}.csv") for c in all_cells], ignore_index=True)
    curves = per_seed(rows, LEVEL, ["task", "demonstrator", "rule"])
    budgets = {(c_task(c), c["demonstrator"]): c["budget"] for c in all_cells}
    step = {(c_task(c), c["demonstrator"]): c["every"] for c in all_cells}
    table = compare(curves, "rule", "round-robin", ["task", "demonstrator"],
                    lambda g: (budgets[(g["task"], g["demonstrator"])], step[(g["task"], g["demonstrator"])]))
    table.to_csv(out / "comparisons.csv", index=False)
    lines = ["# Who to teach next: adaptive turn rules against round-robin", "",
             f"Made by `{command}` in {minutes:.0f} min of one core. R2BC with {seeds} training seeds per cell; the three "
             "rules from the same fresh policies and initial states. AUC: the normalized score averaged over the "
             f"budget points; to {LEVEL}: the first point at which the score reaches {LEVEL} of the expert's "
             "(mean over seeds; a seed that never reaches it counts as one point past the budget, and "
             "\"reached\" says how many did). Differences are the rule's minus round-robin's, paired by seed; "
             "p: two-sided paired t-test; parity: paired TOST within ±0.05 of AUC or ± one evaluation interval "
             "of demonstrations (the finest difference the curve can show); each Holm over all rows of the table; "
             "d_z: mean difference / its sd. Verdict: helps or hurts where p < 0.05, else saturated where both "
             "rules are at the ceiling, no difference where parity p < 0.05, and inconclusive where neither is "
             "shown.", "",
             *glance(table), "", "Every comparison:", "",
             "| task | demonstrator | rule | measure | rule's | round-robin's | difference | d_z | p (Holm) | "
             "parity p (Holm) | reached | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():
        fmt = (lambda v: f"{v:.3f}") if r.measure == "auc" else (lambda v: f"{v:.1f}")
        measure = "AUC" if r.measure == "auc" else f"demos to {LEVEL}"
        reached = f"{r.reached} / {r.baseline_reached} of {r.seeds}" if r.measure == "to_level" else ""
        lines.append(f"| {r.task} | {r.demonstrator} | {r.rule} | {measure} | {fmt(r.arm)} | {fmt(r.baseline)} | "
                     f"{r.difference:+.3f} | {r.d_z:+.2f} | {shown_p(r.p_holm)} | {shown_p(r.p_parity_holm)} | "
                     f"{reached} | {r.verdict} |")
    verdicts = table[table.rule == "uncertainty"].groupby("verdict").size().to_dict()
    lines += ["", "The uncertainty rule (the one a person can use) against round-robin, over every cell and "
              "measure: " + ", ".join(f"{v} {k}" for k, v in sorted(verdicts.items())) + ".", "",
              "How each rule spent the demonstrations, per robot (mean over seeds), at the first evaluation point "
              "and at the final budget, and how many seeds had left some robot taught at most once by the first "
              "point:", "",
              "| task | demonstrator | rule | first point: per robot | seeds with a robot taught at most once | "
              "final budget: per robot |", "|---|---|---|---|---|---|"]
    points = rows.groupby(["task", "demonstrator"]).demos
    first, final = rows[rows.demos == points.transform("min")], rows[rows.demos == points.transform("max")]
    for (task, dem, rule), g in final.groupby(["task", "demonstrator", "rule"], sort=False):
        early = first[(first.task == task) & (first.demonstrator == dem) & (first.rule == rule)]
        starved = sum(min(map(int, s.split())) <= 1 for s in early.taught_per_agent)
        lines.append(f"| {task} | {dem} | {rule} | {per_robot(early)} | {starved} of {len(early)} | "
                     f"{per_robot(g)} |")
    plot(rows, out / "turns.png")
    lines += ["", "![learning curves per rule](turns.png)"]
    return "\n".join(lines) + "\n"


def per_robot(rows) -> str:
    """The demonstrations each robot had, the mean over the rows' seeds."""
    counts = [list(map(int, s.split())) for s in rows.taught_per_agent]
    return " · ".join(f"{sum(c[n] for c in counts) / len(counts):.1f}" for n in range(len(counts[0])))


def glance(table) -> list[str]:
    """One row per cell: each adaptive rule's verdict against round-robin on both measures, with its difference
    (r2bc.experiment.curves.compare: helps, hurts, no difference, saturated, inconclusive, neither reaches it)."""
    rules = [r for r in RULES if r != "round-robin"]
    measures = (("auc", "AUC"), ("to_level", f"demos to {LEVEL}"))
    lines = ["Where an adaptive rule helps, hurts or makes no difference (its difference from round-robin):", "",
             "| task | demonstrator | " + " | ".join(f"{rule}: {name}" for rule in rules for _, name in measures)
             + " |",
             "|---|---|" + "---|" * (len(rules) * len(measures))]
    for (task, dem), g in table.groupby(["task", "demonstrator"], sort=False):
        verdicts = []
        for rule in rules:
            for measure, _ in measures:
                (r,) = g[(g.rule == rule) & (g.measure == measure)].itertuples()
                shown = f"{r.difference:+.3f}" if measure == "auc" else f"{r.difference:+.1f}"
                verdicts.append(r.verdict if r.verdict == "neither reaches it" else f"{r.verdict} ({shown})")
        lines.append(f"| {task} | {dem} | " + " | ".join(verdicts) + " |")
    return lines


def c_task(cell: dict) -> str:
    from r2bc.tasks import get_task

    return get_task(cell["task"]).name


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(rows.groupby(["task", "demonstrator"], sort=False))
    cols = 4
    fig, axes = plt.subplots((len(groups) + cols - 1) // cols, cols, figsize=(4 * cols, 3.2 * ((len(groups) + 3) // 4)),
                             squeeze=False)
    for ax, ((task, dem), g) in zip(axes.flat, groups):
        for rule, h in g.groupby("rule", sort=False):
            m = h.groupby("demos").normalized_score.agg(["mean", "sem"])
            ax.plot(m.index, m["mean"], marker="o", ms=3, label=rule)
            ax.fill_between(m.index, m["mean"] - m["sem"], m["mean"] + m["sem"], alpha=0.2)
        ax.set_title(f"{task} ({dem})", fontsize=9)
        ax.set_xlabel("demonstrations")
        ax.set_ylabel("normalized score")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(groups):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", nargs="+", default=["tasks", "agents"], choices=["tasks", "agents"])
    parser.add_argument("--demonstrators", nargs="+", default=["expert", "person"], choices=["expert", "person"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--per-agent", type=int, default=24)
    parser.add_argument("--out", default="results/turns")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from r2bc.processes import set_threads
    from r2bc.storage.stamps import CellFolder

    set_threads()
    out = Path(args.out)
    folder = CellFolder(out, ("r2bc.experiment.curves", "r2bc.turns"))
    todo = {cell_name(cell): cell for cell in cells(args.part, args.demonstrators, args.per_agent)}
    minutes = folder.run(list(todo), lambda name, path: run_cell(todo[name], args.seeds, out),
                         lambda name: f"budget {todo[name]['budget']}, every {todo[name]['every']}")
    text = summarize(out, list(todo.values()), args.seeds, minutes, folder.command)
    folder.finish(text)
    print(text)


if __name__ == "__main__":
    main()
