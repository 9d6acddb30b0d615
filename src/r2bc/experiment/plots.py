"""Figures like the paper's, as PNG, from a results table (pure functions: table in, file out).

    scores_figure    normalized score vs demonstrations per task, shaded 99% CI (Fig. 2 bottom)
    loss_gap_figure  loss gap vs demonstrations per task (Fig. 3)
    ablation_figure  bars at each task's final budget with 99% CI error bars (Fig. 5)
Every method has one colour and label in every figure; methods with privileged joint demonstrations are
dashed, as in the paper.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from r2bc.stats import final_rows, summarize  # noqa: E402
from r2bc.storage.files import atomic_write  # noqa: E402

STYLE = {
    "r2bc": ("R2BC (ours)", "#1f77b4", "-"),
    "jbc": ("JBC (oracle)", "#d62728", "--"),
    "dec_jbc": ("Decentralized JBC (oracle)", "#ff7f0e", "--"),
    "dagger": ("DAgger (oracle)", "#2ca02c", "--"),
    "dart": ("DART (oracle)", "#9467bd", "--"),
    "dec_dagger": ("Decentralized DAgger (oracle)", "#98df8a", (0, (5, 1, 1, 1))),
    "dec_dart": ("Decentralized DART (oracle)", "#c5b0d5", (0, (5, 1, 1, 1))),
    "offline_noop": ("Offline R2BC, no-op others", "#8c564b", ":"),
    "offline_random": ("Offline R2BC, random others", "#e377c2", ":"),
    "central_r2bc": ("Centralized R2BC", "#17becf", "-."),
}


def _style(method: str):
    return STYLE.get(method, (method, "#7f7f7f", "-"))


def _curves(results: pd.DataFrame, value: str, ylabel: str, title: str, out: Path, methods=None) -> Path:
    tasks = list(dict.fromkeys(results["task"]))
    # wide enough for the title and a 4-column legend even with one task
    fig, axes = plt.subplots(1, len(tasks), figsize=(max(4.2 * len(tasks), 12), 3.8), squeeze=False)
    summary = summarize(results, value)
    for ax, task in zip(axes[0], tasks):
        for method in methods or dict.fromkeys(results["method"]):
            s = summary[(summary.task == task) & (summary.method == method)].sort_values("demos")
            if s.empty:
                continue
            label, color, ls = _style(method)
            ax.plot(s["demos"], s["mean"], linestyle=ls, color=color, label=label, marker="o", ms=3)
            ci = s["ci"].fillna(0)
            ax.fill_between(s["demos"], s["mean"] - ci, s["mean"] + ci, color=color, alpha=0.15, lw=0)
        ax.set_title(task.replace("_", " "))
        ax.set_xlabel("demonstrations")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), frameon=False)
    fig.suptitle(title)
    return _save(fig, out, rect=(0, 0.12, 1, 0.95))


def scores_figure(results: pd.DataFrame, out: Path, methods=None) -> Path:
    seeds = results.groupby(["task", "method", "eval_point"]).size().max()
    return _curves(results, "normalized_score", "normalized score (0 = random, 1 = expert)",
                   f"Normalized score vs demonstrations (mean, shaded 99% CI over {seeds} seeds)", out, methods)


def loss_gap_figure(results: pd.DataFrame, out: Path, methods=None) -> Path:
    return _curves(results, "loss_gap", "loss gap: test − train MSE",
                   "Train–test loss gap vs demonstrations (lower is better; mean, shaded 99% CI)", out, methods)


def _final_bars(results: pd.DataFrame, value: str, ylabel: str, title: str, ax, methods=None, legend=True) -> None:
    """Bars at each task's final budget: ``value``'s mean with 99% CI error bars over seeds, per method."""
    summary = summarize(final_rows(results), value)
    tasks = list(dict.fromkeys(results["task"]))
    methods = list(methods or dict.fromkeys(results["method"]))
    width = 0.8 / len(methods)
    for j, method in enumerate(methods):
        label, color, _ = _style(method)
        xs, ys, es = [], [], []
        for i, task in enumerate(tasks):
            s = summary[(summary.task == task) & (summary.method == method)]
            if not s.empty and s["mean"].notna().iloc[0]:
                xs.append(i + (j - (len(methods) - 1) / 2) * width)
                ys.append(s["mean"].iloc[0])
                es.append(0 if s["ci"].isna().iloc[0] else s["ci"].iloc[0])
        ax.bar(xs, ys, width, yerr=es, color=color, label=label, capsize=2)
    ax.set_xticks(range(len(tasks)), [t.replace("_", " ") for t in tasks])
    ax.set_ylabel(ylabel)
    ax.axhline(0, color="black", lw=0.8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title, fontsize=10)
    if legend:
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False, fontsize=8)


def _save(fig, out: Path, rect=(0, 0, 1, 1)) -> Path:
    fig.tight_layout(rect=rect)
    out = atomic_write(Path(out), lambda p: fig.savefig(p, dpi=120, format=Path(out).suffix[1:]))
    plt.close(fig)
    return out


def ablation_figure(results: pd.DataFrame, out: Path, methods=None) -> Path:
    """Bars at each task's final budget: normalized score with 99% CI error bars."""
    tasks = list(dict.fromkeys(results["task"]))
    fig, ax = plt.subplots(figsize=(2.2 * len(tasks) + 2, 3.8))
    _final_bars(results, "normalized_score", "normalized score at the final budget",
                "Ablations at the final budget (error bars: 99% CI over seeds)", ax, methods)
    return _save(fig, out)


def task_level_figure(results: pd.DataFrame, out: Path, methods=None) -> Path:
    """Success rate and final distance to the goal at each task's final budget: what still separates the
    methods where the normalized score saturates (buzz wire)."""
    tasks = list(dict.fromkeys(results["task"]))
    has_distance = "final_distance" in results and results["final_distance"].notna().any()
    fig, axes = plt.subplots(1 + has_distance, 1, figsize=(2.2 * len(tasks) + 2, 3.4 * (1 + has_distance)),
                             squeeze=False)
    _final_bars(results, "success", "success rate", "Success rate at the final budget (99% CI over seeds)",
                axes[0][0], methods)
    axes[0][0].set_ylim(0, 1.05)  # a rate: error bars from two seeds would otherwise fill the axis
    if has_distance:
        _final_bars(results, "final_distance", "final distance to goal (VMAS units)",
                    "Final distance to the goal at the final budget (lower is better)", axes[1][0], methods,
                    legend=False)
    return _save(fig, out)
