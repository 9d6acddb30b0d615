"""Covariate shift beside the loss gap, for every method and budget of a sweep's results table.

The paper's only evidence on covariate shift is the train-test loss gap (Fig. 3). Every evaluation point of a
sweep also records the shift itself (r2bc.experiment.scoring): for every agent, the energy distance between
the states in its demonstration buffer and the states it visits as its learned team acts on the 50 evaluation
episodes, with its noise floor from two halves of the buffer (r2bc.shift). This module turns those columns
into the report's section and figure:

``shift_lines``: per task, each method's shift at the final budget beside its loss gap, and whether the two rank
the methods alike (Spearman's ρ over the methods, one-sided for agreement, Holm over the tasks).
``shift_figure``: the shift and the loss gap against demonstrations, one column per task, and the two against
each other at the final budget.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from r2bc.stats import final_rows, holm

SHIFT_COLUMNS = ["shift", "shift_floor", "shift_above_floor", "shift_agents"]


def has_shift(results: pd.DataFrame) -> bool:
    """Whether the table records the shift (sweeps made before r2bc measured it at every point do not)."""
    return set(SHIFT_COLUMNS) <= set(results.columns) and results["shift"].notna().any()


def final_points(results: pd.DataFrame) -> pd.DataFrame:
    """One row per (task, method, seed) at the task's final budget (a row of the run's table is repeated for
    every evaluation point it stands for: counted once here)."""
    return final_rows(results).drop_duplicates(["task", "method", "seed"])


def agreement(results: pd.DataFrame) -> pd.DataFrame:
    """Per task, at the final budget: Spearman's ρ between the methods' mean shift and mean loss gap, one-sided p
    for ρ > 0, Holm over the tasks."""
    from scipy import stats as st

    rows = []
    for task, g in final_points(results).groupby("task", sort=False):
        per_method = g.groupby("method", sort=False)[["shift", "loss_gap"]].mean().dropna()
        rho, p = st.spearmanr(per_method["shift"], per_method["loss_gap"], alternative="greater")
        rows.append({"task": task, "methods": len(per_method), "rho": float(rho), "p": float(p)})
    out = pd.DataFrame(rows)
    out["p_holm"] = holm(out.p.fillna(1.0).to_numpy())
    return out


def agreement_sentence(agree: pd.DataFrame) -> str:
    alike = agree[agree.p_holm < 0.05].task.tolist()
    rest = [t for t in agree.task if t not in alike]
    return (f"The covariate shift agrees with the loss gap (ranks the methods alike at the final budget, Spearman's "
            f"ρ > 0 at 5% after Holm) on {len(alike)} of {len(agree)} tasks"
            + (f" ({', '.join(alike)})" if alike else "")
            + (f"; on {', '.join(rest)} the two measures do not rank the methods alike at this power" if rest else "")
            + ".")


def shift_lines(results: pd.DataFrame) -> list[str]:
    """The report's section body: per task and method at the final budget, the shift (mean ± sd over training
    seeds of the mean over agents), the agents above the floor, the floor, the loss gap and the score; then the
    agreement table and its sentence."""
    final = final_points(results)
    lines = ["| task | method | shift (mean ± sd over seeds) | agents above the floor | noise floor | loss gap | "
             "normalized score |", "|---|---|---|---|---|---|---|"]
    for (task, method), g in final.groupby(["task", "method"], sort=False):
        lines.append(f"| {task} | {method} | {g['shift'].mean():.3f} ± {g['shift'].std():.3f} | "
                     f"{int(g.shift_above_floor.sum())} of {int(g.shift_agents.sum())} | {g.shift_floor.mean():.3f} | "
                     f"{g.loss_gap.mean():.4f} | {g.normalized_score.mean():.3f} |")
    agree = agreement(results)
    lines += ["", "| task | methods | Spearman's ρ (shift, loss gap) | p (one-sided, Holm) | the two measures |",
              "|---|---|---|---|---|"]
    for r in agree.itertuples():
        word = "rank the methods alike" if r.p_holm < 0.05 else "agreement not shown"
        lines.append(f"| {r.task} | {r.methods} | {r.rho:+.2f} | {r.p_holm:.3g} | {word} |")
    return lines + ["", agreement_sentence(agree)]


def shift_figure(results: pd.DataFrame, path: Path) -> Path:
    """Three rows, one column per task: the shift against demonstrations (log scale, the noise floor dashed),
    the loss gap against demonstrations, and at the final budget the shift against the loss gap, one point per
    method (means over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.ticker import NullFormatter

    from r2bc.experiment.plots import _style

    tasks = list(dict.fromkeys(results.task))
    points = results.drop_duplicates(["task", "method", "seed", "demos"])
    final = final_points(results)
    fig, axes = plt.subplots(3, len(tasks), figsize=(4.2 * len(tasks), 10), squeeze=False)
    for column, task in enumerate(tasks):
        mine = points[points.task == task]
        for method, g in mine.groupby("method", sort=False):
            label, color, ls = _style(method)
            curve = g.groupby("demos")[["shift", "loss_gap"]].mean()
            axes[0, column].plot(curve.index, curve["shift"], color=color, ls=ls, marker="o", ms=3, label=label)
            axes[1, column].plot(curve.index, curve.loss_gap, color=color, ls=ls, marker="o", ms=3, label=label)
        axes[0, column].axhline(float(mine.shift_floor.mean()), color="grey", lw=0.8, ls="--", label="noise floor")
        axes[0, column].set_yscale("log")  # the offline variants sit tens of times further off than the rest
        _gap_scale(axes[1, column].yaxis, axes[1, column].set_yscale, mine.loss_gap)
        axes[0, column].set_title(task.replace("_", " "))
        for row, ylabel in ((0, "covariate shift (energy distance)"), (1, "loss gap (test − train MSE)")):
            axes[row, column].set_xlabel("demonstrations")
            axes[row, column].set_ylabel(ylabel)
            axes[row, column].grid(alpha=0.3)
        ax = axes[2, column]
        per_method = final[final.task == task].groupby("method", sort=False)[["shift", "loss_gap"]].mean()
        for method, r in per_method.iterrows():
            ax.scatter(r.loss_gap, r["shift"], s=22, color=_style(method)[1])
            ax.annotate(method, (r.loss_gap, r["shift"]), fontsize=7, xytext=(3, 2), textcoords="offset points")
        ax.set_yscale("log")
        _gap_scale(ax.xaxis, ax.set_xscale, per_method.loss_gap)
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("loss gap at the final budget")
        ax.set_ylabel("shift at the final budget")
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), frameon=False)
    fig.suptitle("Covariate shift and the loss gap against demonstrations (means over training seeds)")
    fig.tight_layout(rect=(0, 0.06, 1, 0.97))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _gap_scale(axis, set_scale, gaps: pd.Series) -> None:
    """Logarithmic, as the gaps span decades; symmetric-log where a gap is negative (a team that imitates better
    where it goes than where it was taught), linear within a thousandth of the largest gap. Minor ticks unlabelled
    (log axes label them in crowds)."""
    from matplotlib.ticker import NullFormatter

    if (gaps > 0).all():
        set_scale("log")
    else:
        set_scale("symlog", linthresh=max(float(gaps.abs().max()) * 1e-3, 1e-12))
    axis.set_minor_formatter(NullFormatter())


def shift_section(results: pd.DataFrame, figures: Path) -> list[str]:
    """The report's covariate-shift section, with its figure written into ``figures``."""
    head = ["", "## Covariate shift beside the loss gap", ""]
    if not has_shift(results):
        return head + ["This results table records no covariate shift (a sweep made before r2bc measured it at "
                       "every evaluation point): rerun the sweep into a new folder for it.", ""]
    shift_figure(results, Path(figures) / "shift.png")
    return head + ["At every evaluation point each agent's covariate shift is measured: the energy distance between "
                   "the states in its demonstration buffer and the states it visits as its learned team acts on the "
                   "50 evaluation episodes (features standardised; r2bc.shift), with its noise floor from two halves "
                   "of its buffer; an agent is above the floor when its shift exceeds the floor by 3 of the floor's "
                   "sd. The table is the final budget; every budget is in `results.csv` and `figures/shift.png`.",
                   "", *shift_lines(results), "", "![covariate shift and the loss gap](figures/shift.png)", ""]
