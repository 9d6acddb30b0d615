"""The one rollout loop and the one fit, asked for by methods and answered one at a time or in lockstep.

A method's step (r2bc.methods) and the run loop around it (r2bc.experiment.run) are generators: they yield what
they need — ``Collect`` (episodes to run with these roles) or ``Fit`` (a team to refit on a buffer) — and are
sent the answer (the Episodes, the FitReport). Who answers decides how the work is batched:

    run_alone(task, steps)            each request as it comes: one method of one run (a Ray unit, a test)
    run_lockstep(task, [steps, ...])  every generator advanced to its next request, then every pending
                                      collection (training rounds and evaluations of every method and seed) run
                                      as one VMAS batch (r2bc.collect.collect_many), and the pending fits of
                                      networks of one shape as one ensemble (r2bc.fit.fit_many)

Both give the same answers: each request's policies and demonstrators act on their own episodes only, every
demonstrator call is made per training seed (r2bc.demonstrators.ExpertDemonstrator), and VMAS judges contacts
per episode (r2bc.tasks.envs), so an episode's arithmetic does not depend on which others share its batch. What
lockstep buys is fewer, larger batches: a VMAS step costs about the same for 20 episodes as for 400.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generator, Union

import torch

from r2bc.buffer import Buffers
from r2bc.collect import collect_many
from r2bc.fit import FitSettings, fit_many
from r2bc.policies import Team
from r2bc.rollout import Actor, Roles
from r2bc.tasks import Task
from r2bc.timing import timed


@dataclass(frozen=True)
class Collect:
    """Run the episodes ``seeds`` [S, M] with ``roles``; answered with their Episodes [S, M, ...]."""

    seeds: torch.Tensor
    roles: Union[Roles, Actor]
    phase: str = "collection"
    """Where the time is counted: collection (demonstrations) or evaluation."""


@dataclass(frozen=True)
class Fit:
    """Refit ``team`` on ``buffer`` (warm start); answered with the FitReport."""

    team: Team
    buffer: Buffers
    settings: FitSettings
    fit_index: int


Steps = Generator[Union[Collect, Fit, None], Any, Any]


def batch_invariant() -> bool:
    """Whether this process gives an episode the same arithmetic in any batch: torch's scalar CPU kernels (see
    r2bc/__init__.py; False when torch was imported before r2bc, or with R2BC_VECTORIZED=1)."""
    return torch.backends.cpu.get_cpu_capability() == "DEFAULT"


def run_alone(task: Task, steps: Steps, device: str = "cpu") -> Any:
    """Answer ``steps``'s requests one at a time; its return value."""
    return run_lockstep(task, [steps], device)[0]


def run_lockstep(task: Task, many: list[Steps], device: str = "cpu") -> list:
    """Advance every generator of ``many`` together; their return values, in order."""
    results: list = [None] * len(many)
    pending: dict[int, Union[Collect, Fit]] = {}

    def resume(i: int, answer) -> None:
        try:
            pending[i] = many[i].send(answer)
        except StopIteration as done:
            results[i] = done.value

    for i in range(len(many)):
        resume(i, None)
    while pending:
        asked, answers = dict(pending), {}
        pending.clear()
        collects = [(i, r) for i, r in asked.items() if isinstance(r, Collect)]
        if collects:
            phase = "evaluation" if all(r.phase == "evaluation" for _, r in collects) else "collection"
            with timed(phase):
                episodes = collect_many(task, [(r.seeds, r.roles) for _, r in collects], device=device)
            answers.update({i: ep for (i, _), ep in zip(collects, episodes)})
        fits: dict = {}  # refits of networks of one shape and settings: one ensemble
        for i, r in asked.items():
            if r is None:  # "after this round": waiting on another generator's answer (shared demonstrations)
                answers[i] = None
            elif isinstance(r, Fit):
                fits.setdefault((tuple(r.team.net.sizes), r.settings), []).append((i, r))
        for (_, settings), group in fits.items():
            with timed("fitting"):
                reports = fit_many([(r.team, r.buffer, r.fit_index) for _, r in group], settings, device)
            answers.update({i: report for (i, _), report in zip(group, reports)})
        for i in asked:
            resume(i, answers[i])
    return results
