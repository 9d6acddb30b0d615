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
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pandas as pd
import torch
from tqdm import tqdm

from r2bc.methods import METHODS
from r2bc.run import RunConfig, collect_results, method_done, prepare_run, run_experiment, run_one_method
from r2bc.tasks import get_task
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


def task_folder(folder: Path, task: str) -> Path:
    """A task's run folder in a sweep folder (its name, made safe for a file system)."""
    from r2bc.experts import task_slug

    return Path(folder) / task_slug(get_task(task))


def _phases(start: float) -> dict:
    """Wall seconds since ``start`` and the collection / fitting / evaluation split of r2bc.timing."""
    out = {"wall_seconds": round(time.perf_counter() - start, 1), **{k: round(v, 1) for k, v in SECONDS.items()}}
    out["collection"] = round(out.pop("collection and fitting", 0.0) - out.get("fitting", 0.0), 1)
    return out


def run_sweep(profile_name: str, folder: Path, tasks=None, progress: bool = True, engine: str = "local",
              address: Optional[str] = None, device: str = "cpu") -> pd.DataFrame:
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
            run_experiment(config, task_folder(folder, task), progress=progress)
            timing[task] = _phases(task_start)
        failures, cpus = [], 1
    else:
        timing, failures, cpus = _run_on_ray(configs, folder, progress, address)
    timing["sweep"] = {"engine": engine, "cpus": cpus, "tasks": list(configs),
                       "wall_seconds": round(time.perf_counter() - start, 1)}
    # the sweep's table holds every task run into this folder so far, not only this call's
    done = sorted(folder.glob("*/results.csv"))
    results = pd.concat([pd.read_csv(f) for f in done], ignore_index=True)
    results.to_csv(folder / "results.csv", index=False)
    previous = json.loads((folder / "timing.json").read_text()) if (folder / "timing.json").exists() else {}
    (folder / "timing.json").write_text(json.dumps({**previous, **timing}, indent=2) + "\n")
    if failures:
        raise SweepFailed(f"{len(failures)} unit(s) failed after a retry: "
                           + "; ".join(f"{f['task']} {f['method']}: {f['error']}" for f in failures)
                           + f" (details in {folder / 'failures.json'}; rerun the sweep to retry them)")
    return results


class SweepFailed(RuntimeError):
    """Some units failed (after a retry); the others are done and saved."""


def _unit(config_json: dict, folder: str, method: str) -> dict:
    """One unit in a Ray worker: one method on one task, all its seeds. Returns its rows and its time."""
    from r2bc.cli import set_threads

    set_threads()  # one torch thread, as the local engine: the same numbers
    SECONDS.clear()
    start = time.perf_counter()
    rows = run_one_method(RunConfig.from_json(config_json), Path(folder), method)
    return {"rows": rows, "timing": _phases(start), "node": os.uname().nodename}


#: Methods that refit after every round (or every DAgger/DART iteration): several times the cost of a method
#: that fits once on its demonstrations.
_REFITTING = ("r2bc", "central_r2bc", "dagger", "dart")


def _expected_seconds(folder: Path, config: RunConfig, task: str, method: str) -> float:
    """A unit's cost: its time in an earlier run into this folder's timing.json, else a rough guess from its
    budget and whether it refits as it goes."""
    timing = folder / "timing.json"
    if timing.exists():
        units = json.loads(timing.read_text()).get(task, {}).get("units", {})
        if method in units:
            return units[method]["wall_seconds"]
    return config.budget * config.seeds * (3.0 if method in _REFITTING else 1.0)


def _run_on_ray(configs: dict[str, RunConfig], folder: Path, progress: bool, address: Optional[str]):
    try:
        import ray
    except ImportError:
        raise ValueError("the ray engine needs Ray: pip install -c constraints.txt -e '.[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:  # a local Ray on every core of this machine
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"R2BC_THREADS": os.environ.get("R2BC_THREADS", "1")}})
    cpus = int(ray.cluster_resources().get("CPU", 0))
    try:
        units = []
        for task, config in configs.items():
            prepare_run(config, task_folder(folder, task))  # the folder and its reference, once, before the units race for them
            units += [(task, m) for m in config.methods]
        todo = [(t, m) for t, m in units if not method_done(task_folder(folder, t), m)]
        # the longest first, so that the last unit to finish is a short one (longest processing time first)
        todo.sort(key=lambda u: -_expected_seconds(folder, configs[u[0]], *u))
        # Ray hides the GPUs from a task that asks for none; units on cuda share each GPU between a CPU's worth
        gpus = int(ray.cluster_resources().get("GPU", 0))
        on_gpu = any(torch.device(c.device).type == "cuda" for c in configs.values())
        if on_gpu and not gpus:
            raise ValueError("--device cuda with --engine ray: the Ray cluster has no GPU")
        remote = ray.remote(num_cpus=1, num_gpus=gpus / max(1, cpus) if on_gpu else 0, max_retries=1,
                            retry_exceptions=True)(_unit)
        pending = {remote.remote(configs[t].to_json(), str(task_folder(folder, t).resolve()), m): (t, m)
                   for t, m in todo}
        bar = tqdm(total=len(units), initial=len(units) - len(todo), desc=f"sweep on Ray ({cpus} CPUs)",
                   unit="unit", disable=not progress)
        timing: dict = {t: {"units": {}} for t in configs}
        failures = []
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            task, method = pending.pop(ready[0])
            try:
                result = ray.get(ready[0])
                timing[task]["units"][method] = {**result["timing"], "node": result["node"]}
                bar.set_postfix_str(f"{task} {method} {result['timing']['wall_seconds']:.0f} s")
            except Exception as exc:  # retried once by Ray already: record it, never drop it
                cause = getattr(exc, "cause", None) or exc
                failures.append({"task": task, "method": method, "error": f"{type(cause).__name__}: {cause}",
                                 "traceback": "".join(traceback.format_exception(exc))[-4000:]})
                tqdm.write(f"unit {task} {method} failed: {type(cause).__name__}: {cause}")
            bar.update(1)
        bar.close()
        (folder / "failures.json").write_text(json.dumps(failures, indent=2) + "\n")
        for task, config in configs.items():
            collect_results(config, task_folder(folder, task))
            done = timing[task]["units"].values()
            for phase in ("collection", "fitting", "evaluation"):
                timing[task][phase] = round(sum(u.get(phase, 0.0) for u in done), 1)
            timing[task]["core_seconds"] = round(sum(u["wall_seconds"] for u in done), 1)
        return timing, failures, cpus
    finally:
        if started_here:
            ray.shutdown()
