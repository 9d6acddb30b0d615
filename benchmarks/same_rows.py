"""Are two sweeps' rows the same, bitwise? Every (task, method, seed, eval_point) the two results tables share.

    python benchmarks/same_rows.py results/full/results.csv /tmp/ray-nav/results.csv

Prints, per task and method held by both, how many rows they share and how many are bitwise equal in every
column but the timings, the largest difference where they are not, and which rows only one of them has; exits 1
if a shared row differs.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pandas as pd

KEY = ["task", "method", "seed", "eval_point"]


def compare(a: pd.DataFrame, b: pd.DataFrame) -> tuple[list[str], bool]:
    both = a.merge(b, on=KEY, suffixes=("_a", "_b"))
    columns = [c for c in a.columns if c not in KEY and c in b.columns]
    lines, same_everywhere = [], True
    for (task, method), g in both.groupby(["task", "method"], sort=False):
        differs = np.zeros(len(g), dtype=bool)
        worst = 0.0
        for c in columns:
            x, y = g[f"{c}_a"].to_numpy(), g[f"{c}_b"].to_numpy()
            if np.issubdtype(x.dtype, np.number) and np.issubdtype(y.dtype, np.number):
                unequal = ~((x == y) | (np.isnan(x.astype(float)) & np.isnan(y.astype(float))))
                if unequal.any():
                    worst = max(worst, float(np.nanmax(np.abs(x.astype(float) - y.astype(float))[unequal])))
            else:
                unequal = x.astype(str) != y.astype(str)
            differs |= unequal
        same_everywhere &= not differs.any()
        lines.append(f"{task} {method}: {len(g)} rows shared, {int((~differs).sum())} bitwise equal"
                     + (f", largest difference {worst:.3g}" if differs.any() else ""))
    for name, table, other in (("first", a, b), ("second", b, a)):
        only = table.merge(other[KEY], on=KEY, how="left", indicator=True)
        only = only[only["_merge"] == "left_only"]
        for task, g in only.groupby("task", sort=False):
            methods = list(dict.fromkeys(g.method))
            lines.append(f"{task}: {len(g)} rows only in the {name} ({', '.join(methods)})")
    return lines, same_everywhere


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("first")
    parser.add_argument("second")
    parser.add_argument("--out", help="also write what it prints to this file (with the command that made it)")
    args = parser.parse_args()
    lines, same = compare(pd.read_csv(args.first), pd.read_csv(args.second))
    lines.append("every shared row bitwise equal" if same else "SOME SHARED ROWS DIFFER")
    print("\n".join(lines))
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(f"python benchmarks/same_rows.py {args.first} {args.second}\n" + "\n".join(lines) + "\n")
    sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()
