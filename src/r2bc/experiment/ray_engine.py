"""The Ray engine of ``r2bc sweep --engine ray``: units (task x method, all seeds) as Ray tasks, on every core
here or on a cluster (``--address``); the same rows as the local engine (r2bc.experiment.sweep).

The longest units go first (their time in an earlier run into the folder, else a guess from budget and
refits), so the last to finish is a short one. Finished units are skipped on a rerun; a unit that fails is
retried once, then recorded in ``failures.json`` and named in the sweep's error, never dropped.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from pathlib import Path
from typing import Optional

import torch
from tqdm import tqdm

from r2bc.experiment.run import RunConfig, collect_results, method_done, prepare_run, run_one_method, task_folder
from r2bc.processes import set_threads
from r2bc.storage.files import write_json
from r2bc.timing import SECONDS, phases


def _unit(config_json: dict, folder: str, method: str) -> dict:
    """One unit in a Ray worker: one method on one task, all its seeds. Returns its rows and its time."""
    set_threads()  # one torch thread, as the local engine: the same numbers
    SECONDS.clear()
    start = time.perf_counter()
    rows = run_one_method(RunConfig.from_json(config_json), Path(folder), method)
    return {"rows": rows, "timing": phases(start), "node": os.uname().nodename}


#: Methods that refit after every round (or every DAgger/DART iteration): several times the cost of a method
#: that fits once on its demonstrations.
_REFITTING = ("r2bc", "central_r2bc", "dagger", "dart", "dec_dagger", "dec_dart")


def _expected_seconds(folder: Path, config: RunConfig, task: str, method: str) -> float:
    """A unit's cost: its time in an earlier run into this folder's timing.json, else a rough guess from its
    budget and whether it refits as it goes."""
    timing = folder / "timing.json"
    if timing.exists():
        units = json.loads(timing.read_text()).get(task, {}).get("units", {})
        if method in units:
            return units[method]["wall_seconds"]
    return config.budget * config.seeds * (3.0 if method in _REFITTING else 1.0)


def run_on_ray(configs: dict[str, RunConfig], folder: Path, progress: bool, address: Optional[str],
               accept_weak_expert: bool = False):
    try:
        import ray
    except ImportError:
        raise ValueError("the ray engine needs Ray: pip install -c constraints.txt -e '.[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        # one torch thread and torch's kernels, chosen before a worker imports torch: the local engine's
        # (r2bc/__init__.py), for the same rows
        env = {"env_vars": {"R2BC_THREADS": os.environ.get("R2BC_THREADS", "1"),
                            "ATEN_CPU_CAPABILITY": os.environ.get("ATEN_CPU_CAPABILITY", "")}}
        if address:
            ray.init(address=address, log_to_driver=False, runtime_env=env)
        else:  # a local Ray on every core of this machine
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False, runtime_env=env)
    cpus = int(ray.cluster_resources().get("CPU", 0))
    try:
        units = []
        for task, config in configs.items():
            prepare_run(config, task_folder(folder, task), accept_weak_expert)  # the folder and its reference, once, before the units race for them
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
        write_json(folder / "failures.json", failures)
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
