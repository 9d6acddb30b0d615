"""One full-profile task on a GPU against the CPU, in one invocation on one machine. Not run by CI.

    python benchmarks/gpu.py [--task navigation] [--devices cpu cuda] [--out results/gpu]

Runs the full profile's run of ``--task`` (every method, its budget, seeds and evaluation points) once per
device with ``r2bc sweep --profile full --task T --device D`` into ``OUT/<device>``, and writes
``OUT/timing.json`` and ``OUT/summary.md``: wall seconds per device and their collection / fitting /
evaluation split (r2bc.timing), the machine (CPU cores, GPU name), and the final normalized score per method
on each device. A GPU's initial states are other draws than the CPU's (see r2bc.tasks.reset_episodes), so the
scores agree statistically, not bitwise. Asking for cuda where torch sees no GPU stops with that message before
anything runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd


def machine() -> dict:
    import torch

    return {"cpu_cores": os.cpu_count(), "cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
            "gpu": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="navigation")
    parser.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    parser.add_argument("--profile", default="full")
    parser.add_argument("--out", default="results/gpu")
    args = parser.parse_args()
    from r2bc.tasks import check_device

    for device in args.devices:
        try:
            check_device(device)
        except ValueError as exc:
            raise SystemExit(f"benchmarks/gpu.py: {exc}") from None
    out = Path(args.out)
    timing = {"machine": machine(), "task": args.task, "profile": args.profile}
    scores = []
    for device in args.devices:
        folder = out / device.replace(":", "")
        shutil.rmtree(folder, ignore_errors=True)  # a timing, so never a resumed folder
        cmd = [sys.executable, "-m", "r2bc.cli", "sweep", "--profile", args.profile, "--task", args.task,
               "--device", device, "--out", str(folder), "--quiet"]
        print("$ " + " ".join(cmd[2:]), flush=True)
        if subprocess.run(cmd).returncode:
            raise SystemExit(f"the {device} run failed")
        sweep_timing = json.loads((folder / "timing.json").read_text())
        timing[device] = sweep_timing[args.task]
        results = pd.read_csv(folder / "results.csv")
        last = results[results.eval_point == results.eval_point.max()]
        scores.append(last.groupby("method").normalized_score.agg(["mean", "std"]).add_prefix(f"{device} "))
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    lines = [f"# {args.task}, {args.profile} profile, on {', '.join(args.devices)}", "",
             f"Machine: {timing['machine']}", "", "| device | wall s | collection s | fitting s | evaluation s |",
             "|---|---|---|---|---|"]
    for device in args.devices:
        t = timing[device]
        lines.append(f"| {device} | {t['wall_seconds']} | {t.get('collection')} | {t.get('fitting')} | "
                     f"{t.get('evaluation')} |")
    if len(args.devices) > 1:
        base = timing[args.devices[0]]["wall_seconds"]
        lines += ["", "Wall time relative to " + args.devices[0] + ": " + ", ".join(
            f"{d} {timing[d]['wall_seconds'] / base:.2f}x" for d in args.devices[1:])]
    table = pd.concat(scores, axis=1).round(3)
    lines += ["", "Final normalized score per method (mean, std over seeds):", "",
              "| method | " + " | ".join(table.columns) + " |", "|---|" + "---|" * len(table.columns),
              *(f"| {m} | " + " | ".join(str(v) for v in row) + " |" for m, row in table.iterrows()), "",
              f"Made by `python benchmarks/gpu.py --task {args.task} --profile {args.profile} --devices "
              f"{' '.join(args.devices)}`."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
