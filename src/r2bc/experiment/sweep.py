"""The paper's simulated study: tasks x methods x training seeds x budget points, one long results table.

    r2bc sweep --profile quick     a few minutes: every task and method, 2 seeds, short budgets
    r2bc sweep --profile full      the paper's protocol: 10 seeds, 50 evaluation episodes, long budgets
    r2bc sweep --engine ray        the same units of work as Ray tasks: every core here, or a cluster
    r2bc report --results DIR      figures and the claim-by-claim reproduction report from a sweep folder

Each task is one run folder (r2bc.run), so a killed sweep resumes where it stopped; within a task the training
seeds share every VMAS batch and every fit. The unit of work is one method on one task with all its training
seeds (they share batches, and a method's rows are the same alone as beside the others): the local engine runs
the units one after another (JBC and decentralized JBC then share their demonstrations), the Ray engine as
Ray tasks, as many at once as there are CPUs, and both give the same rows. Finished units are skipped on a
rerun; an unfinished one resumes from its checkpoint. A unit that fails is retried once, then recorded in
``failures.json`` with its error, and the sweep ends with an error naming it after every other unit is done.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pandas as pd

from r2bc.experiment import heldout
from r2bc.experiment.run import RunConfig, run_experiment, task_folder
from r2bc.methods import METHODS
from r2bc.storage.files import atomic_write, write_json
from r2bc.tasks import PAPER_TASKS, get_task
from r2bc.timing import SECONDS, phases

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
DEFAULT_TASKS = PAPER_TASKS


ENGINES = ("local", "ray")


def sweep_configs(profile_name: str, tasks=None, device: str = "cpu") -> dict[str, RunConfig]:
    """task -> its run's config under ``profile_name`` (simulated and fit on ``device``)."""
    if profile_name not in PROFILES:
        raise ValueError(f"unknown profile {profile_name!r}; expected one of {', '.join(PROFILES)}")
    profile = PROFILES[profile_name]
    configs = {}
    for task in tasks or DEFAULT_TASKS:
        if task in profile.budgets:
            budget, every = profile.budgets[task]
        elif task.startswith("vmas:"):  # any VMAS scenario: whole rounds, as many per agent as the profile's navigation
            n = get_task(task).n_agents
            budget, every = (n * b // 3 for b in profile.budgets["navigation"])
        else:
            raise ValueError(f"profile {profile_name!r} has no budget for task {task!r}; it has "
                             f"{', '.join(profile.budgets)} (and vmas:<scenario> tasks)")
        configs[task] = RunConfig(task=task, methods=profile.methods, budget=budget, seeds=profile.seeds,
                                  eval_every=every, device=device)
    return configs


def run_sweep(profile_name: str, folder: Path, tasks=None, progress: bool = True, engine: str = "local",
              address: Optional[str] = None, device: str = "cpu", accept_weak_expert: bool = False) -> pd.DataFrame:
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")
    configs = sweep_configs(profile_name, tasks, device)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if engine == "local":
        timing = {}
        for task, config in configs.items():
            SECONDS.clear()
            task_start = time.perf_counter()
            run_experiment(config, task_folder(folder, task), progress=progress, accept_weak_expert=accept_weak_expert)
            timing[task] = phases(task_start)
        failures, cpus = [], 1
    else:
        from r2bc.experiment.ray_engine import run_on_ray  # Ray is an extra: imported only for its engine

        timing, failures, cpus = run_on_ray(configs, folder, progress, address, accept_weak_expert)
    timing["sweep"] = {"engine": engine, "cpus": cpus, "tasks": list(configs),
                       "wall_seconds": round(time.perf_counter() - start, 1)}
    # the sweep's table holds every task run into this folder so far, not only this call's
    done = sorted(folder.glob("*/results.csv"))
    results = pd.concat([pd.read_csv(f) for f in done], ignore_index=True)
    atomic_write(folder / "results.csv", lambda p: results.to_csv(p, index=False))
    heldout.gather(sorted(folder.glob(f"*/{heldout.FILE}")), folder / heldout.FILE)
    previous = json.loads((folder / "timing.json").read_text()) if (folder / "timing.json").exists() else {}
    write_json(folder / "timing.json", {**previous, **timing})
    if failures:
        raise SweepFailed(f"{len(failures)} unit(s) failed after a retry: "
                           + "; ".join(f"{f['task']} {f['method']}: {f['error']}" for f in failures)
                           + f" (details in {folder / 'failures.json'}; rerun the sweep to retry them)")
    return results


class SweepFailed(RuntimeError):
    """Some units failed (after a retry); the others are done and saved."""
