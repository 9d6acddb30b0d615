"""Where does doing nothing already score near the expert? Standing still against random and the expert, by horizon.

    python benchmarks/trivial_policies.py [--tasks navigation buzz_wire robot_navigation] [--horizons 50 100 200]

For each task and horizon, and the task's own (``task[horizon=H]``: the named task cut at H steps), the shipped expert, uniform
random actions (8 action streams) and standing still on the 50 evaluation episodes, and standing still's
normalized score (0 = random, 1 = the expert): where it is near 1, the paper's score cannot tell a good policy
from one that does nothing, whatever the method. Writes ``summary.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from r2bc.experiment.experts import expert_table
from r2bc.experts import expert_path, load_expert
from r2bc.processes import set_threads
from r2bc.tasks import get_task


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", nargs="+", default=["navigation", "buzz_wire", "robot_navigation"])
    parser.add_argument("--horizons", nargs="+", type=int, default=[50, 100, 200])
    parser.add_argument("--out", default="results/trivial-policies")
    args = parser.parse_args()
    set_threads()
    lines = ["# Standing still against random and the expert, by horizon", "",
             "Returns on the 50 evaluation episodes (random: mean over 8 action streams); standing still's normalized "
             "score = (still - random) / (expert - random). The experts were trained at each task's own horizon.", "",
             "| task | horizon | expert | random | standing still | still, normalized | expert success |",
             "|---|---|---|---|---|---|---|"]
    for name in args.tasks:
        base = get_task(name)
        expert = load_expert(base, expert_path(base))
        for horizon in sorted(set(args.horizons) | {base.horizon}):  # and the task's own
            row = expert_table(get_task(f"{name}[horizon={horizon}]"), expert, heuristic=False)
            own = " (its own)" if horizon == base.horizon else ""
            lines.append(f"| {name} | {horizon}{own} | {row['expert']:.3f} | {row['random']:.3f} | {row['still']:.3f} | "
                         f"{row['still_normalized']:.2f} | {row['expert_success']:.0%} |")
            print(lines[-1], flush=True)
    lines += ["", f"Made by `python benchmarks/trivial_policies.py --tasks {' '.join(args.tasks)} --horizons "
              f"{' '.join(map(str, args.horizons))}`."]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    from r2bc.storage.stamps import script_command, write_stamp

    write_stamp(out, script_command())  # the code these numbers came from


if __name__ == "__main__":
    main()
