"""The paper's simulated study: tasks x methods x training seeds x budget points, one long results table.

    r2bc sweep --profile quick     a few minutes: every task and method, 2 seeds, short budgets
    r2bc sweep --profile full      the paper's protocol: 10 seeds, 50 evaluation episodes, long budgets
    r2bc sweep --engine ray        the same units of work as Ray tasks: every core here, or a cluster
    r2bc report --results DIR      figures and the claim-by-claim reproduction report from a sweep folder

Each task is one run folder (r2bc.run), so a killed sweep resumes where it stopped. The local engine runs each
task as one lockstep run (r2bc.engine: every method and training seed of the task advancing together, each
round's episodes and each evaluation one VMAS batch), as many tasks at once as there are cores, each in a
worker process that ends with the sweep. The Ray engine's unit is one method on one task with all its seeds,
as Ray tasks; a seed's rows do not depend on what shares its batches, so both engines give the same rows. Finished units are skipped on a
rerun; an unfinished one resumes from its checkpoint. A unit that fails is retried once, then recorded in
``failures.json`` with its error, and the sweep ends with an error naming it after every other unit is done.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import wait
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pandas as pd

from r2bc.experiment import heldout
from tqdm import tqdm

from r2bc.engine import batch_invariant
from r2bc.experiment.run import RunConfig, prepare_run, progress_of, run_experiment, task_folder
from r2bc.methods import METHODS
from r2bc.processes import Worker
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


def sweep_configs(profile_name: str, tasks=None, device: str = "cpu", turns: str = "round-robin",
                  teachers: int = 1) -> dict[str, RunConfig]:
    """task -> its run's config under ``profile_name`` (simulated and fit on ``device``; R2BC taught under the
    turn rule ``turns`` or by ``teachers`` simulated teachers: r2bc.turns)."""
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
                                  eval_every=every, device=device, turns=turns, teachers=teachers)
    return configs


def _task_unit(job: tuple) -> dict:
    """One task in a worker process of the local engine: every method and seed in lockstep; its time."""
    config_json, folder, accept_weak_expert = job
    SECONDS.clear()
    start = time.perf_counter()
    run_experiment(RunConfig.from_json(config_json), Path(folder), progress=False,
                   accept_weak_expert=accept_weak_expert)
    return {**phases(start), "batch_invariant": batch_invariant()}


#: Seconds per demonstration and training seed of each task's lockstep run, measured on the full profile on a
#: 2-core CPU (r2bc 0.5.0): the local engine's guess at a task's cost before it has run into a folder.
SECONDS_PER_DEMO = {"navigation": 0.25, "balance": 0.21, "buzz_wire": 0.53, "transport": 0.29}


def _expected_seconds(folder: Path, task: str, config: RunConfig) -> float:
    """A task's cost: its time in an earlier run into this folder, else the measured rate (SECONDS_PER_DEMO)."""
    timing = folder / "timing.json"
    if timing.exists() and "wall_seconds" in json.loads(timing.read_text()).get(task, {}):
        return json.loads(timing.read_text())[task]["wall_seconds"]
    return config.budget * config.seeds * SECONDS_PER_DEMO.get(task, 0.25)


def _run_local(configs: dict, folder: Path, progress: bool, accept_weak_expert: bool, jobs: int) -> tuple:
    """The local engine: each task one lockstep run, ``jobs`` tasks at a time in worker processes (that end with
    this one), the longest first so that the last to finish is a short one."""
    for task, config in configs.items():  # the folders and references first, with any error said here
        prepare_run(config, task_folder(folder, task), accept_weak_expert)
    order = sorted(configs, key=lambda t: -_expected_seconds(folder, t, configs[t]))
    jobs = max(1, min(jobs, len(order)))
    if jobs == 1:
        return {t: _task_unit((configs[t].to_json(), str(task_folder(folder, t)), accept_weak_expert))
                for t in order}, 1
    pool = Worker(niceness=0, processes=jobs)
    timing = {}
    total = sum(configs[t].budget * len(configs[t].methods) for t in order)
    try:
        futures = {pool.submit(_task_unit, (configs[t].to_json(), str(task_folder(folder, t)), accept_weak_expert)): t
                   for t in order}
        bar = tqdm(total=total, desc=f"sweep ({jobs} processes, each task's methods in lockstep)", unit="demo",
                   disable=not progress)
        waiting = set(futures)
        while waiting:
            finished, waiting = wait(waiting, timeout=5)
            for future in finished:
                task = futures[future]
                timing[task] = future.result()
                tqdm.write(f"{task}: {timing[task]['wall_seconds'] / 60:.1f} min")
            bar.n = sum(sum(progress_of(task_folder(folder, t)).values()) for t in order)
            bar.refresh()
        bar.close()
        pool.pool.shutdown(wait=True)  # every task done: let the processes end on their own
    finally:
        pool.close()
    return {t: timing[t] for t in order}, jobs


def run_sweep(profile_name: str, folder: Path, tasks=None, progress: bool = True, engine: str = "local",
              address: Optional[str] = None, device: str = "cpu", accept_weak_expert: bool = False,
              jobs: int = 0, turns: str = "round-robin", teachers: int = 1) -> pd.DataFrame:
    """``jobs``: the local engine's processes (0: one per core); ``turns``, ``teachers``: sweep_configs."""
    jobs = jobs or os.cpu_count() or 1
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")
    configs = sweep_configs(profile_name, tasks, device, turns, teachers)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    if engine == "local":
        timing, cpus = _run_local(configs, folder, progress, accept_weak_expert, jobs)
        failures = []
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
