"""The paper's simulated study: tasks x methods x training seeds x budget points, one long results table.

    r2bc sweep --profile quick     a few minutes: every task and method, 2 seeds, short budgets
    r2bc sweep --profile full      the paper's protocol: 10 seeds, 50 evaluation episodes, long budgets
    r2bc report --results DIR      figures and the claim-by-claim reproduction report from a sweep folder

Each task is one run folder (r2bc.run), so a killed sweep resumes where it stopped; within a task the training
seeds share every VMAS batch and every fit, and JBC and decentralized JBC share their demonstrations.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from r2bc.methods import METHODS
from r2bc.run import RunConfig, run_experiment
from r2bc.timing import SECONDS

ALL_METHODS = tuple(METHODS)


@dataclass(frozen=True)
class Profile:
    seeds: int
    budgets: dict
    """task -> (budget, eval_every) in demonstration episodes."""
    methods: tuple = ALL_METHODS


PROFILES = {
    "quick": Profile(seeds=2, budgets={"navigation": (12, 6), "balance": (12, 6), "buzz_wire": (8, 4),
                                       "transport": (12, 6), "robot_navigation": (6, 3), "block_pushing": (6, 3)}),
    # Past the paper's crossing points (R2BC overtakes JBC after 96, 144 and 54 demonstrations on navigation,
    # balance and buzz wire) so that each curve can level off; transport's curves were still rising at 144.
    "full": Profile(seeds=10, budgets={"navigation": (144, 24), "balance": (216, 36), "buzz_wire": (96, 16),
                                      "transport": (288, 48), "robot_navigation": (240, 48),
                                      "block_pushing": (240, 48)}),
}
#: What a sweep runs unless ``--task`` says otherwise: the paper's simulated study (section V).
DEFAULT_TASKS = ("navigation", "balance", "buzz_wire", "transport")


def run_sweep(profile_name: str, folder: Path, tasks=None, progress: bool = True) -> pd.DataFrame:
    if profile_name not in PROFILES:
        raise ValueError(f"unknown profile {profile_name!r}; expected one of {', '.join(PROFILES)}")
    profile = PROFILES[profile_name]
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    timing = {}
    for task in tasks or DEFAULT_TASKS:
        if task not in profile.budgets:
            raise ValueError(f"profile {profile_name!r} has no budget for task {task!r}; it has "
                             f"{', '.join(profile.budgets)}")
        budget, every = profile.budgets[task]
        SECONDS.clear()
        start = time.perf_counter()
        config = RunConfig(task=task, methods=profile.methods, budget=budget, seeds=profile.seeds, eval_every=every)
        run_experiment(config, folder / task, progress=progress)
        timing[task] = {"wall_seconds": round(time.perf_counter() - start, 1),
                        **{k: round(v, 1) for k, v in SECONDS.items()}}
        timing[task]["collection"] = round(timing[task].pop("collection and fitting", 0.0)
                                           - timing[task].get("fitting", 0.0), 1)
    # the sweep's table holds every task run into this folder so far, not only this call's
    done = [folder / t / "results.csv" for t in profile.budgets if (folder / t / "results.csv").exists()]
    results = pd.concat([pd.read_csv(f) for f in done], ignore_index=True)
    results.to_csv(folder / "results.csv", index=False)
    previous = json.loads((folder / "timing.json").read_text()) if (folder / "timing.json").exists() else {}
    (folder / "timing.json").write_text(json.dumps({**previous, **timing}, indent=2) + "\n")
    return results
