"""Refits and background evaluation, in processes of their own.

The live loop never fits or evaluates on its own thread: a fit is a Python loop of thousands of small torch
ops, which would hold the GIL between them and delay ticks. Each job is a plain dict in and a plain dict out
(tensors pickle across processes), run by a one-process pool with one torch thread. The loop fits nothing in
place: the worker fits a copy and the session swaps whole policies in between episodes.
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import Future, ProcessPoolExecutor

import torch


BACKGROUND_NICENESS = 10
"""Workers run at a lower priority than the live loop: on a machine with few cores a refit must never take the
core a tick needs (the loop waits for a refit only between episodes)."""


def _init_worker() -> None:
    import os

    from r2bc.cli import set_threads

    set_threads()
    try:
        os.nice(BACKGROUND_NICENESS)
    except OSError:  # not permitted here: run at the same priority
        pass


def _team(job: dict):
    from r2bc.policies import DECENTRALIZED, Team

    team = Team(DECENTRALIZED, [job["seed"]], job["n_agents"], job["obs_dim"], job["action_dim"],
                tuple(job["hidden"]), job.get("action_low"), job.get("action_high"))
    team.load_state_dict(job["team"])
    return team


def refit(job: dict) -> dict:
    """Fit a copy of the session's team on its buffer (r2bc.fit.fit, warm start, the session's fit index)."""
    from r2bc.buffer import Demos
    from r2bc.fit import FitSettings, fit

    start = time.perf_counter()
    team = _team(job)
    report = fit(team, Demos.from_state_dict(job["buffer"]), FitSettings(**job["fit"]), fit_index=job["fit_index"])
    return {"version": job["version"], "demos": job["demos"], "team": team.state_dict(), "steps": report.steps,
            "train_loss": report.train_loss.mean().item(), "holdout_loss": report.holdout_loss.mean().item(),
            "seconds": round(time.perf_counter() - start, 3)}


def reference(job: dict) -> dict:
    """The random and expert returns on the 50 evaluation episodes (the normalized score's 0 and 1)."""
    from dataclasses import asdict

    from r2bc.evaluate import reference as measure
    from r2bc.experts import load_expert
    from r2bc.tasks import get_task, observation_size

    task = get_task(job["task"])
    expert = load_expert(task, job.get("expert"), obs_dim=observation_size(task))
    return asdict(measure(task, expert))


def score(job: dict) -> dict:
    """The team's return, success and normalized score on the 50 evaluation episodes."""
    from r2bc.evaluate import Reference, evaluate
    from r2bc.tasks import get_task

    start = time.perf_counter()
    task = get_task(job["task"])
    episodes = evaluate(task, _team(job).act)
    ret = episodes.returns.mean().item()
    ref = Reference(**job["reference"])
    return {"version": job["version"], "demos": job["demos"], "return": ret,
            "normalized_score": float(ref.normalize(ret)), "success": episodes.success.float().mean().item(),
            "seconds": round(time.perf_counter() - start, 3)}


def warm_up() -> bool:
    """Import torch and VMAS in the worker before the first real job needs them."""
    import r2bc.fit  # noqa: F401
    import r2bc.evaluate  # noqa: F401

    torch.zeros(1)
    return True


class Worker:
    """One background process for one kind of job (refits, or evaluations)."""

    def __init__(self):
        self.pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_init_worker)
        self.pool.submit(warm_up)

    def submit(self, fn, job: dict) -> Future:
        return self.pool.submit(fn, job)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
