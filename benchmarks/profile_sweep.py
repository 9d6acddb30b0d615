"""Where a sweep's time goes, per task, beside its lower bound: raw VMAS stepping of the same env-steps.

    python benchmarks/profile_sweep.py [--profile full|quick] [--tasks ...] [--out results/profile]

Each task runs as the local engine runs it (r2bc.engine: every method and seed in lockstep), in this process, one
task after another, into a scratch folder. Phases: resets (seeding each episode), acting (the policies and
demonstrators of every request), VMAS stepping, recording (the rest of each rollout step), fitting, and
bookkeeping (everything else: evaluation rows, checkpoints, results). The lower bound steps a fresh VMAS env of
each batch size the run used, as many steps as it took, with zero actions: what the same simulation costs with
nothing of r2bc around it. ``summary.md``: the table; ``profile.json``: the numbers. (Not ``profile.py``: with
benchmarks/ on sys.path, as the tests put it, that name hides the standard library's profile module, which
cProfile and torch import.)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import torch

from r2bc.engine import batch_invariant
from r2bc.evaluate import cached_reference
from r2bc.experiment.run import run_experiment
from r2bc.experiment.sweep import sweep_configs
from r2bc.experts import expert_path, load_expert
from r2bc.processes import set_threads
from r2bc.tasks import get_task, make_env, observation_size
from r2bc.timing import ROLLOUT_BATCHES, ROLLOUT_SECONDS, SECONDS

PHASES = ("resets", "acting", "vmas stepping", "recording", "fitting", "bookkeeping")


def raw_vmas_seconds(task, batches: Counter) -> float:
    """Stepping fresh VMAS envs of these (batch size -> steps) with zero actions."""
    total = 0.0
    for size, steps in batches.items():
        env = make_env(task, size)
        env.reset()
        zeros = task.env_actions(torch.zeros(size, task.n_agents, task.action_dim))
        start = time.perf_counter()
        for _ in range(steps):
            env.step(zeros)
        total += time.perf_counter() - start
    return total


def warm_references(config) -> None:
    """Measure (or read) the expert's kept references before the clock starts: a first run after a change to the
    code that measures them measures them again (6 rollouts more per task), and the profile is of the sweep."""
    task = get_task(config.task)
    expert = load_expert(task, config.expert, obs_dim=observation_size(task))
    expert_file = Path(config.expert) if config.expert else expert_path(task)
    for heldout in (False, True):
        cached_reference(task, expert, expert_file, heldout=heldout, device=config.device)


def profile_task(task_name: str, config, scratch: Path) -> dict:
    warm_references(config)
    SECONDS.clear()
    ROLLOUT_SECONDS.clear()
    ROLLOUT_BATCHES.clear()
    start = time.perf_counter()
    run_experiment(config, scratch / task_name.replace(":", "_"), progress=False)
    wall = time.perf_counter() - start
    parts = {"resets": ROLLOUT_SECONDS["resets"], "acting": ROLLOUT_SECONDS["acting"],
             "vmas stepping": ROLLOUT_SECONDS["vmas stepping"],
             "recording": ROLLOUT_SECONDS["stepping and recording"] - ROLLOUT_SECONDS["vmas stepping"],
             "fitting": SECONDS["fitting"]}
    parts["bookkeeping"] = wall - sum(parts.values())
    batches = Counter()
    for size, steps in ROLLOUT_BATCHES:
        batches[size] += steps
    lower = raw_vmas_seconds(get_task(task_name), batches)
    return {"wall_seconds": wall, **parts, "raw_vmas_seconds": lower, "rollouts": len(ROLLOUT_BATCHES),
            "env_steps": sum(size * steps for size, steps in ROLLOUT_BATCHES),
            "mean_batch": sum(size * steps for size, steps in ROLLOUT_BATCHES) / max(1, sum(batches.values()))}


def write_summary(results: dict, args, out: Path) -> None:
    lines = ["# Where the time goes", "",
             f"`python benchmarks/profile_sweep.py --profile {args.profile}` ({os.cpu_count()}-core CPU, one task at a time "
             f"in one process, every method and seed of a task in lockstep; batch-invariant kernels: "
             f"{'yes' if batch_invariant() else 'no'}). Seconds per phase; lower bound: raw VMAS stepping of the "
             "same env-steps at the same batch sizes, zero actions, nothing of r2bc around it. The expert's "
             "references are measured (or read) before each task's clock starts.", "",
             "| task | wall | " + " | ".join(PHASES) + " | rollouts | mean batch | lower bound | wall / lower bound |",
             "|---|---|" + "---|" * len(PHASES) + "---|---|---|---|"]
    for task, r in results.items():
        lines.append(f"| {task} | {r['wall_seconds']:.1f} | " + " | ".join(f"{r[p]:.1f}" for p in PHASES)
                     + f" | {r['rollouts']} | {r['mean_batch']:.0f} | {r['raw_vmas_seconds']:.1f} | "
                       f"{r['wall_seconds'] / r['raw_vmas_seconds']:.2f} |")
    total = {k: sum(r[k] for r in results.values()) for k in ("wall_seconds", "raw_vmas_seconds", *PHASES)}
    lines.append(f"| all | {total['wall_seconds']:.1f} | " + " | ".join(f"{total[p]:.1f}" for p in PHASES)
                 + f" | | | {total['raw_vmas_seconds']:.1f} | {total['wall_seconds'] / total['raw_vmas_seconds']:.2f} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--profile", default="full", choices=["quick", "full"])
    parser.add_argument("--tasks", nargs="+", default=None)
    parser.add_argument("--out", default="results/profile")
    args = parser.parse_args()
    set_threads()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix="r2bc-profile-"))
    results = {}
    try:
        for task, config in sweep_configs(args.profile, args.tasks).items():
            print(f"{task} ...", flush=True, file=sys.stderr)
            results[task] = profile_task(task, config, scratch)
            (out / "profile.json").write_text(json.dumps(results, indent=2) + "\n")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    write_summary(results, args, out)
    from r2bc.storage.stamps import script_command, write_stamp

    write_stamp(out, script_command())  # the code these numbers came from


if __name__ == "__main__":
    main()
