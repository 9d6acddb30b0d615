"""Covariate shift beside the loss gap: every method of a sweep folder at its final budget.

The paper's only evidence on covariate shift is the train-test loss gap (Fig. 3). ``measure`` gives the other
half of the picture: for every task, method, training seed and agent, the energy distance between the states
in that agent's demonstration buffer and the states it visits as its learned team acts on the 50 evaluation
episodes (r2bc.shift.covariate_shift, with its noise floor from two halves of the buffer). The final policies
and buffers are the run folder's own (``<method>/policy.pt``, ``<method>/state.pt``); the evaluation is rerun
from them, and its mean return must be the one the run recorded (``return_matches``), so the states measured
are the states the run's score came from.

``shift_lines``: per task, each method's shift beside its loss gap, and whether the two rank the methods alike
(Spearman's ρ over the methods, one-sided for agreement, Holm over the tasks).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

COLUMNS = ["task", "method", "seed", "agent", "shift", "floor", "floor_spread", "above_floor", "loss_gap",
           "normalized_score", "return_matches"]


def measure(folder: Path, progress=print) -> pd.DataFrame:
    """The shift of every (task, method, seed, agent) of the sweep folder ``folder`` at the final budget."""
    from r2bc.evaluate import evaluate
    from r2bc.experiment.run import RunConfig
    from r2bc.methods import MethodState
    from r2bc.policies import load_policy
    from r2bc.shift import agent_shifts
    from r2bc.storage.files import load_torch
    from r2bc.tasks import get_task

    rows = []
    for run in sorted(p.parent for p in Path(folder).glob("*/config.json")):
        config = RunConfig.from_json(json.loads((run / "config.json").read_text())["config"])
        task = get_task(config.task)
        results = pd.read_csv(run / "results.csv")
        for method in config.methods:
            team, _ = load_policy(run / method / "policy.pt")
            state = MethodState.from_dict(load_torch(run / method / "state.pt"))
            episodes = evaluate(task, team.act, len(team.seeds), device=config.device)
            shifts = agent_shifts(state.buffer.obs, state.buffer.keep, episodes.obs, episodes.alive)
            mine = results[results.method == method]
            final = mine[mine.demos == mine.demos.max()].drop_duplicates("seed").set_index("seed")
            for i, seed in enumerate(team.seeds):
                recorded = final.loc[seed]
                matches = math.isclose(episodes.returns[i].mean().item(), recorded["return"], rel_tol=1e-6,
                                       abs_tol=1e-6)
                for agent, shift in enumerate(shifts[i]):
                    if shift is None:
                        continue
                    rows.append({"task": task.name, "method": method, "seed": seed, "agent": agent,
                                 "shift": shift.distance, "floor": shift.floor, "floor_spread": shift.floor_spread,
                                 "above_floor": shift.above_floor, "loss_gap": recorded["loss_gap"],
                                 "normalized_score": recorded["normalized_score"], "return_matches": matches})
            progress(f"{task.name} {method}: measured")
    return pd.DataFrame(rows, columns=COLUMNS)


def agreement(table: pd.DataFrame) -> pd.DataFrame:
    """Per task: Spearman's ρ between the methods' mean shift and mean loss gap, one-sided p for ρ > 0, Holm."""
    from scipy import stats as st

    from r2bc.stats import holm

    rows = []
    for task, g in table.groupby("task", sort=False):
        per_method = g.groupby("method", sort=False)[["shift", "loss_gap"]].mean()
        rho, p = st.spearmanr(per_method["shift"], per_method["loss_gap"], alternative="greater")
        rows.append({"task": task, "methods": len(per_method), "rho": float(rho), "p": float(p)})
    out = pd.DataFrame(rows)
    out["p_holm"] = holm(out.p.to_numpy())
    return out


def shift_lines(table: pd.DataFrame) -> list[str]:
    """The report's section: per task, each method's shift beside its loss gap, and the agreement sentence."""
    agree = agreement(table)
    lines = ["| task | method | shift (mean ± sd over seeds) | agents above the floor | noise floor | loss gap | "
             "normalized score |", "|---|---|---|---|---|---|---|"]
    for (task, method), g in table.groupby(["task", "method"], sort=False):
        per_seed = g.groupby("seed")["shift"].mean()
        lines.append(f"| {task} | {method} | {per_seed.mean():.3f} ± {per_seed.std():.3f} | "
                     f"{int(g.above_floor.sum())} of {len(g)} | {g.floor.mean():.3f} | {g.loss_gap.mean():.4f} | "
                     f"{g.normalized_score.mean():.3f} |")
    lines += ["", "| task | methods | Spearman's ρ (shift, loss gap) | p (one-sided, Holm) | the two measures |",
              "|---|---|---|---|---|"]
    for r in agree.itertuples():
        word = "rank the methods alike" if r.p_holm < 0.05 else "agreement not shown"
        lines.append(f"| {r.task} | {r.methods} | {r.rho:+.2f} | {r.p_holm:.3g} | {word} |")
    alike = agree[agree.p_holm < 0.05].task.tolist()
    lines += ["", f"The covariate shift agrees with the loss gap (ranks the methods alike, Spearman's ρ > 0 at 5% "
              f"after Holm) on {len(alike)} of {len(agree)} tasks" + (f" ({', '.join(alike)})" if alike else "")
              + (f"; on {', '.join(t for t in agree.task if t not in alike)} the two measures do not rank the "
                 "methods alike at this power" if len(alike) < len(agree) else "") + "."]
    if not table.return_matches.all():
        bad = table[~table.return_matches][["task", "method"]].drop_duplicates()
        lines.append(f"Warning: the rerun evaluation did not give the recorded return for "
                     f"{', '.join(f'{t} {m}' for t, m in bad.itertuples(index=False))}.")
    return lines


def shift_figure(table: pd.DataFrame, path: Path) -> None:
    """Shift against loss gap, one panel per task, one point per method (mean over seeds and agents); both axes
    logarithmic (the loss gap's linear near zero)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(table.task.unique())
    fig, axes = plt.subplots(1, len(tasks), figsize=(4 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        per_method = table[table.task == task].groupby("method", sort=False)[["shift", "loss_gap", "floor"]].mean()
        ax.scatter(per_method.loss_gap, per_method["shift"], s=18)
        for method, r in per_method.iterrows():
            ax.annotate(method, (r.loss_gap, r["shift"]), fontsize=7, xytext=(3, 2), textcoords="offset points")
        ax.axhline(float(np.mean(per_method.floor)), color="grey", lw=0.8, ls="--", label="noise floor")
        ax.set_yscale("log")  # the offline variants sit tens of times further off than the rest
        ax.set_xscale("symlog", linthresh=1e-3)  # a loss gap can be slightly negative
        ax.set_title(task, fontsize=9)
        ax.set_xlabel("loss gap (test − train MSE)")
        ax.set_ylabel("covariate shift (energy distance)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
