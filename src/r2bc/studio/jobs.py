"""Refits and background evaluation, in processes of their own.

The live loop never fits or evaluates on its own thread: a fit is a Python loop of thousands of small torch
ops, which would hold the GIL between them and delay ticks. Each job is a typed record in and one out (they
pickle across processes), run by a one-process ``r2bc.processes.Worker`` with one torch thread that ends with
its parent. The loop fits nothing in place: the worker fits a copy and the session swaps whole policies in
between episodes.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import torch

from r2bc.buffer import Buffers
from r2bc.evaluate import Reference, cached_reference, evaluate, kept_reference
from r2bc.experts import expert_path, load_expert
from r2bc.fit import fit
from r2bc.policies import DECENTRALIZED, Team, TeamShape
from r2bc.processes import Worker
from r2bc.session import RefitJob, RefitResult
from r2bc.storage.episodes import read_episode, to_demos
from r2bc.tasks import get_task, observation_size


@dataclass(frozen=True)
class ScoreJob:
    """Score one version of a session's policies on the 50 evaluation episodes."""

    task: str
    version: int
    demos: Optional[int]
    shape: TeamShape
    seed: int
    hidden: tuple
    team: dict
    reference: dict
    """The score's 0 and 1 (r2bc.evaluate.Reference as a dict)."""


@dataclass(frozen=True)
class ScoreResult:
    """A version's score on the 50 evaluation episodes: a manifest line and the page's chart point."""

    version: int
    demos: Optional[int]
    returns: float
    normalized_score: float
    success: float
    seconds: float

    def to_json(self) -> dict:
        return {"version": self.version, "demos": self.demos, "return": self.returns,
                # JSON has no NaN: a task without a normalized score (the expert returns what random does) has null
                "normalized_score": self.normalized_score if self.normalized_score == self.normalized_score else None,
                "success": self.success, "seconds": self.seconds}


@dataclass(frozen=True)
class ReferenceJob:
    task: str
    expert: Optional[str]


def _team(shape: TeamShape, seed: int, hidden: tuple, state: dict) -> Team:
    team = Team(DECENTRALIZED, [seed], shape, hidden)
    team.load_state_dict(state)
    return team


_KEPT: dict[str, tuple[tuple, Buffers]] = {}
"""This worker's demonstrations per session: (their files, their buffer), grown by each refit with what is new."""


def refit_buffer(job: RefitJob) -> Buffers:
    """The buffer the refit trains on, bitwise ``Session.buffer(job.demos)``: the demonstrations this worker has
    read before, those added since (read from the session's files, the truth), then the takeovers. A worker that
    started afresh (or another session) reads them all, once."""
    task = get_task(job.task)
    files, kept = _KEPT.get(job.session, ((), None))
    if kept is None or job.demo_files[: len(files)] != files:
        files, kept = (), None
    new = [read_episode(Path(f), task) for f in job.demo_files[len(files):]]
    if new:
        part = to_demos(new, task, new[0].obs.shape[-1])
        kept = part if kept is None else kept.add(part)
    _KEPT.clear()  # one session per studio: only the newest is worth its memory
    _KEPT[job.session] = (tuple(job.demo_files), kept)
    if job.extra is None:
        return kept
    extra = Buffers.from_state_dict(job.extra)
    return extra if kept is None else kept.add(extra)


def refit(job: RefitJob) -> RefitResult:
    """Fit a copy of the session's team on its buffer (r2bc.fit.fit, warm start from the session's policies and
    its fit index, as ``r2bc train`` refits: the studio stays bitwise equal to it)."""
    start = time.perf_counter()
    team, buffer = _team(job.shape, job.seed, job.hidden, job.team), refit_buffer(job)
    report = fit(team, buffer, job.fit, fit_index=job.fit_index)
    ensemble = None
    if job.ensemble is not None:  # the uncertainty rule's networks, as r2bc train refits them after the policies
        from r2bc.needs import refit_ensemble, session_ensemble

        networks = session_ensemble(get_task(job.task), job.seed, job.hidden)
        networks.load_state_dict(job.ensemble)
        ensemble = refit_ensemble(networks, buffer, job.seed, job.fit, job.fit_index)
    return RefitResult(version=job.version, demos=job.demos, team=team.state_dict(), steps=report.steps,
                       train_loss=report.train_loss.mean().item(), holdout_loss=report.holdout_loss.mean().item(),
                       seconds=round(time.perf_counter() - start, 3), ensemble=ensemble)


def measure_reference(job: ReferenceJob) -> dict:
    """The random and expert returns on the 50 evaluation episodes (the normalized score's 0 and 1), measured
    once per expert checkpoint and kept beside it (r2bc.evaluate.cached_reference): every later session, and
    every step of a study, reads it back."""
    task = get_task(job.task)
    expert = load_expert(task, job.expert, obs_dim=observation_size(task))
    return asdict(cached_reference(task, expert, expert_file(job)))


def expert_file(job: ReferenceJob) -> Path:
    return Path(job.expert) if job.expert else expert_path(get_task(job.task))


def kept_reference_of(job: ReferenceJob) -> Optional[dict]:
    """The kept reference, read here without a worker, or None where it must be measured."""
    kept = kept_reference(get_task(job.task), expert_file(job))
    return None if kept is None else asdict(kept)


def score(job: ScoreJob) -> ScoreResult:
    """The team's return, success and normalized score on the 50 evaluation episodes."""
    start = time.perf_counter()
    task = get_task(job.task)
    episodes = evaluate(task, _team(job.shape, job.seed, job.hidden, job.team).act)
    ret = episodes.returns.mean().item()
    return ScoreResult(version=job.version, demos=job.demos, returns=ret,
                       normalized_score=float(Reference(**job.reference).normalize(ret)),
                       success=episodes.success.float().mean().item(), seconds=round(time.perf_counter() - start, 3))


def _warm_up() -> None:
    """Import torch and VMAS in the worker before the first real job needs them."""
    torch.zeros(1)


def background_worker() -> Worker:
    """A worker process for refits or scores (it ends with this process)."""
    return Worker(warm_up=_warm_up)
