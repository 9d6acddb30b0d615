"""Several teachers at once: R2BC taught by K = 1, 2, 3 simulated people, each driving a robot of its own.

    python benchmarks/teachers.py [--tasks navigation navigation[agents=6] transport] [--teachers 1 2 3]
                                  [--seeds 10] [--out results/teachers]

Teacher j is the task's expert seen through a simulated person of its own (reaction delay 0.25, 0.2 or 0.3 s,
stick noise 0.1, its own noise seed). With K teachers a round is ⌈N/K⌉ episodes in which every robot is
demonstrated once (r2bc.turns.TeacherSchedule); the robots no teacher drives act with their current policies.
Budgets and evaluation points are the full profile's (for N = 6 the sweep's rule: N/3 times navigation's).

A demonstration costs its teacher one episode (horizon × dt seconds), so at a budget of D demonstrations the
teachers together have spent D episodes of person-time, and the clock D / N × ⌈N/K⌉ episodes: the same
person-minutes for every K, fewer wall-clock minutes the more teachers there are. What K changes besides is
how many robots a person drives in each episode while the others run learned policies — the question is
whether that costs score per person-minute. ``summary.md``: the final score, the area under the curve and
the demonstrations (person-minutes) and wall-clock minutes to 0.9 of the expert's score per K, each K against
one teacher paired by seed (Holm over every comparison); ``teachers.png``: score against person-minutes and
against wall-clock minutes. Finished cells are kept: a rerun resumes.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LEVEL = 0.9


def budget_of(task) -> tuple[int, int]:
    from r2bc.experiment.profiles import PROFILES

    budgets = PROFILES["full"].budgets
    if task.name in budgets:
        return budgets[task.name]
    n = task.n_agents  # a task with other settings: the sweep's rule, N/3 times navigation's budget
    return tuple(n * b // 3 for b in budgets["navigation"])


def teachers_for(task, expert, k: int) -> list:
    """K simulated people, as ``r2bc train --teachers K --reaction-delay 0.25 --stick-noise 0.1`` makes them."""
    from r2bc.demonstrators import DemonstratorSpec, Imperfections
    from r2bc.turns import seat_demonstrators

    return seat_demonstrators(DemonstratorSpec("expert", Imperfections(reaction_delay=0.25, stick_noise=0.1)),
                              task, expert, k)


def run_cell(task_name: str, ks: list[int], seeds: int, path: Path) -> None:
    import pandas as pd

    from r2bc.demonstrators import ExpertDemonstrator
    from r2bc.engine import run_lockstep
    from r2bc.evaluate import cached_reference
    from r2bc.experiment.curves import learning_curve
    from r2bc.experts import expert_path, load_expert
    from r2bc.methods import Context
    from r2bc.tasks import get_task, observation_size
    from r2bc.turns import TeacherSchedule, episodes_per_round

    task = get_task(task_name)
    expert = load_expert(task, obs_dim=observation_size(task))
    ref = cached_reference(task, expert, expert_path(task))
    budget, every = budget_of(task)
    points = sorted(set(range(every, budget + 1, every)) | {budget})
    curves = []
    for k in ks:
        seats = teachers_for(task, expert, k)
        ctx = Context(task, seats[0], list(range(seeds)), budget=budget, expert=ExpertDemonstrator(expert))
        curves.append(learning_curve(ctx, TeacherSchedule(seats), points, ref, {"task": task.name, "teachers": k}))
    rows = [row for rows, _, _ in run_lockstep(task, curves) for row in rows]
    episode_minutes = task.horizon * task.dt / 60
    for row in rows:
        k, n = row["teachers"], task.n_agents
        row["person_minutes"] = row["demos"] * episode_minutes
        row["wall_minutes"] = row["demos"] // n * episodes_per_round(n, k) * episode_minutes
    pd.DataFrame(rows).to_csv(path, index=False)


def summarize(rows, seeds: int, minutes: float, command: str, out: Path) -> str:
    from r2bc.experiment.curves import compare, per_seed, shown_p
    from r2bc.tasks import get_task
    from r2bc.turns import episodes_per_round

    curves = per_seed(rows.assign(teachers=rows.teachers.astype(str)), LEVEL, ["task", "teachers"])
    info = {name: (get_task(name), *budget_of(get_task(name))) for name in rows.task.unique()}
    table = compare(curves, "teachers", "1", ["task"], lambda g: info[g["task"]][1:])
    table.to_csv(out / "comparisons.csv", index=False)
    lines = ["# Several teachers at once: score per person-minute and per wall-clock minute", "",
             f"Made by `{command}` in {minutes:.0f} min of one core. R2BC, {seeds} training seeds, K simulated "
             "people (the expert 0.25 / 0.2 / 0.3 s late, stick noise 0.1) each driving one robot per episode; "
             "an episode is one person-episode per driving teacher. Minutes are episode time (horizon × dt), "
             "without the countdowns between episodes.", "",
             "| task | teachers | final score (mean ± sd) | person-minutes | wall-clock minutes | AUC | "
             f"person-minutes to {LEVEL} | wall-clock minutes to {LEVEL} | reached |",
             "|---|---|---|---|---|---|---|---|---|"]
    for (task, k), g in curves.groupby(["task", "teachers"], sort=False):
        t, budget, _ = info[task]
        minute = t.horizon * t.dt / 60
        per_round = episodes_per_round(t.n_agents, int(k))
        reached = g.to_level[g.to_level.map(math.isfinite)]
        to_person = f"{reached.mean() * minute:.1f}" if len(reached) else "not reached"
        to_wall = f"{(reached // t.n_agents * per_round).mean() * minute:.1f}" if len(reached) else "not reached"
        lines.append(f"| {task} | {k} | {g.final.mean():.3f} ± {g.final.std():.3f} | {budget * minute:.0f} | "
                     f"{budget // t.n_agents * per_round * minute:.0f} | {g.auc.mean():.3f} | {to_person} | "
                     f"{to_wall} | {len(reached)} of {len(g)} |")
    lines += ["", "K teachers against one, paired by seed at the same demonstrations (the same person-minutes); "
              "p: two-sided paired t-test; parity: paired TOST within ±0.05 of AUC or ± one evaluation interval of "
              "demonstrations; each Holm over every row. Verdict: helps or hurts where p < 0.05, else saturated "
              "at the ceiling, no difference where parity p < 0.05, inconclusive where neither is shown:", "",
              "| task | teachers | measure | K's | one teacher's | difference | d_z | p (Holm) | parity p (Holm) | "
              "verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in table.itertuples():  # AUC to 3 decimals; demonstrations, a mean over seeds, to one
        measure, digits = ("AUC", 3) if r.measure == "auc" else (f"demos to {LEVEL}", 1)
        lines.append(f"| {r.task} | {r.rule} | {measure} | {r.arm:.{digits}f} | {r.baseline:.{digits}f} | "
                     f"{r.difference:+.{digits}f} | {r.d_z:+.2f} | {shown_p(r.p_holm)} | {shown_p(r.p_parity_holm)} | "
                     f"{r.verdict} |")
    plot(rows, out / "teachers.png")
    lines += ["", "![score against person-minutes and wall-clock minutes](teachers.png)"]
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(rows.task.unique())
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.2 * len(tasks), 6.4), squeeze=False)
    for col, task in enumerate(tasks):
        g = rows[rows.task == task]
        for row, clock in enumerate(("person_minutes", "wall_minutes")):
            ax = axes[row, col]
            for k, h in g.groupby("teachers"):
                m = h.groupby(clock).normalized_score.agg(["mean", "sem"])
                ax.plot(m.index, m["mean"], marker="o", ms=3, label=f"{k} teacher{'s' if k > 1 else ''}")
                ax.fill_between(m.index, m["mean"] - m["sem"], m["mean"] + m["sem"], alpha=0.2)
            ax.set_title(task, fontsize=9)
            ax.set_xlabel(clock.replace("_", "-").replace("wall", "wall-clock"))
            ax.set_ylabel("normalized score")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["navigation", "navigation[agents=6]", "transport"])
    parser.add_argument("--teachers", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="results/teachers")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    import pandas as pd

    from r2bc.processes import set_threads
    from r2bc.storage.stamps import CellFolder
    from r2bc.tasks import get_task, task_slug

    set_threads()
    out = Path(args.out)
    folder = CellFolder(out, ("r2bc.experiment.curves", "r2bc.turns"))
    todo = {task_slug(get_task(task)): task for task in args.tasks}
    minutes = folder.run(list(todo), lambda name, path: run_cell(todo[name], args.teachers, args.seeds, path),
                         lambda name: f"K = {args.teachers}")
    rows = pd.concat([pd.read_csv(folder.cell(name)) for name in todo], ignore_index=True)
    text = summarize(rows, args.seeds, minutes, folder.command, out)
    folder.finish(text)
    print(text)


if __name__ == "__main__":
    main()
