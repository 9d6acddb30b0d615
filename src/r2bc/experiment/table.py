"""What ``r2bc train`` prints: the normalized score per evaluation point and method, and one line saying what it
shows."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from r2bc.stats import summarize

#: Up to this many training seeds the table shows each seed's score beside the mean: a 99% interval from two
#: or three seeds (Student t with 1-2 degrees of freedom) is honest but too wide to read.
PER_SEED_UP_TO = 3


def _value(results: pd.DataFrame) -> str:
    """The normalized score, or the episode return where there is none (the expert returns what random does)."""
    return "return" if results["normalized_score"].isna().all() else "normalized_score"


def format_table(results: pd.DataFrame) -> str:
    """Normalized score per evaluation point (rows) and method (columns).

    With more than ``PER_SEED_UP_TO`` training seeds: mean ± 99% CI over seeds; with fewer, the mean and each
    seed's score in brackets. Round-robin methods evaluated after the last whole round below a point are
    listed under the table with where they were evaluated.
    """
    value = _value(results)
    summary = summarize(results, value)
    n_seeds = int(summary["n_seeds"].max())
    if n_seeds > PER_SEED_UP_TO:
        header = f"mean ± 99% CI over {n_seeds} training seeds"
        cells = [f"{m:6.3f} ± {c:.3f}" if c == c else f"{m:6.3f}" for m, c in zip(summary["mean"], summary["ci"])]
    else:
        header = (f"mean over {n_seeds} training seed{'s' * (n_seeds > 1)}"
                  + (", each seed's score in brackets" if n_seeds > 1 else ""))
        cells = [f"{m:6.3f}" + (" [" + " ".join(f"{v:.2f}" for v in vals) + "]" if len(vals) > 1 else "")
                 for m, vals in zip(summary["mean"], summary["values"])]
    summary["cell"] = cells
    table = summary.pivot(index="eval_point", columns="method", values="cell")
    table.index.name = "demos"
    methods = list(dict.fromkeys(results["method"]))
    if value == "return":
        header = "episode return (no normalized score: the expert returns what random does), " + header
    lines = [header, table[methods].to_string()]
    for method in methods:
        s = summary[summary.method == method]
        moved = s[s["demos"] != s["eval_point"]]
        if len(moved):
            where = ", ".join(f"{d:g} for {p}" for d, p in zip(moved["demos"], moved["eval_point"]))
            lines.append(f"{method} gives whole rounds (one demonstration per agent): evaluated at {where}")
    return "\n".join(lines)


def conclusion(results: pd.DataFrame, folder: Path) -> str:
    """One line saying what the table shows, and where the run folder is."""
    value = _value(results)
    summary = summarize(results, value)
    last = summary[summary["eval_point"] == summary["eval_point"].max()]
    parts = [f"{row.method} {row.mean:.2f}" for row in last.itertuples()]
    steps = ", ".join(f"{row.method} {row.labelled_steps:,.0f}" for row in last.itertuples())
    point = int(last["eval_point"].iloc[0])
    reach = "of the expert's score (0 = random)" if value == "normalized_score" else "of episode return"
    return (f"At {point} demonstrations the learned teams reach {', '.join(parts)} {reach}, labelling {steps} "
            f"agent-steps per seed. Run folder: {folder}")
