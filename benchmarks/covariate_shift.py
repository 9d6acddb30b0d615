"""Covariate shift, measured, beside the loss gap: every method of a sweep folder at its final budget.

    python benchmarks/covariate_shift.py [--results results/full] [--out results/covariate-shift]

For every task, method, training seed and agent of the sweep folder: the energy distance between the states in
the agent's demonstration buffer and the states it visits as its team acts on the 50 evaluation episodes, with
its noise floor (r2bc.experiment.covariate). Writes ``shift.csv``, ``summary.md`` and ``shift.png``; then
``r2bc report --results RESULTS --shift OUT`` sets the table beside the report's loss gap.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results/full")
    parser.add_argument("--out", default="results/covariate-shift")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "src"))
    from r2bc.experiment.covariate import measure, shift_figure, shift_lines
    from r2bc.processes import set_threads
    from r2bc.storage.stamps import PendingStamp, script_command

    set_threads()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    command = script_command()
    stamp = PendingStamp(command, ("r2bc.experiment.covariate",), measured=args.results)
    started = time.monotonic()
    table = measure(Path(args.results), progress=lambda line: print(line, flush=True))
    table.to_csv(out / "shift.csv", index=False)
    shift_figure(table, out / "shift.png")
    minutes = (time.monotonic() - started) / 60
    text = "\n".join([
        "# Covariate shift beside the loss gap", "",
        f"Made by `{command}` in {minutes:.0f} min from the final policies and buffers of `{args.results}`. Shift: "
        "the energy distance between the states in each agent's demonstration buffer and the states it visits as "
        "its team acts on the 50 evaluation episodes (features standardised; r2bc.shift), averaged over agents; "
        "noise floor: the same distance between two halves of the buffer; an agent is above the floor where its "
        "shift exceeds the floor by 3 of the floor's sd. Loss gap: the run's own (test − train MSE).", "",
        *shift_lines(table), "", "![shift against loss gap](shift.png)", ""])
    (out / "summary.md").write_text(text)
    stamp.write(out)
    print(text)


if __name__ == "__main__":
    main()
