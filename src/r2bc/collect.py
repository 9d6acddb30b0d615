"""Whole batched episodes: the study's way of running the one rollout (r2bc.rollout).

Every method of the paper collects data the same way: batched episodes in which ``Roles`` say who drives and
who labels each agent of each episode, and which labels are stored. Methods differ only in the roles they pass.

Batch layout used throughout r2bc: episodes are indexed [S, M] — S groups (training seeds, each with its own
learned policies) of M episodes each — and agents by N. A VMAS env of S*M episodes runs them all at once.
"""

from __future__ import annotations

import time
from typing import Callable, Optional, Union

import torch
from vmas.simulator.environment import Environment

from r2bc.rollout import Actor, Episodes, Roles, Rollout
from r2bc.tasks import Task, make_env
from r2bc.timing import ROLLOUT_BATCHES, ROLLOUT_SECONDS

__all__ = ["Actor", "Episodes", "Roles", "collect", "collect_many", "zero_actor", "random_actor"]


def collect(
    task: Task,
    seeds: torch.Tensor,
    roles: Union[Roles, Actor],
    env: Optional[Environment] = None,
    probe: Optional[Callable[[Environment], torch.Tensor]] = None,
    device: str = "cpu",
) -> Episodes:
    """Run S*M episodes of ``task`` as one VMAS batch and record them.

    seeds    [S, M] int: episode (s, m) starts from the initial state drawn from seeds[s, m] (r2bc.tasks.
             reset_episodes), so it does not depend on the batch it runs in.
    roles    who drives, labels and keeps (r2bc.rollout.Roles); a plain actor obs [S, M, N, O] -> actions
             [S, M, N, A] drives every agent, with its own actions as labels.
    env      an env of S*M episodes from ``make_env`` to reuse (building one costs more than resetting it).
    probe    env -> [S*M, ...]: something to record before each step that the observations do not show (e.g.
             the positions of every entity).
    device   where VMAS simulates a new env (``cuda`` on a GPU); the policies, the recording and what comes
             back stay on the CPU.
    """
    return collect_many(task, [(seeds, roles)], env, probe, device)[0]


def collect_many(
    task: Task,
    requests: list[tuple[torch.Tensor, Union[Roles, Actor]]],
    env: Optional[Environment] = None,
    probe: Optional[Callable[[Environment], torch.Tensor]] = None,
    device: str = "cpu",
) -> list[Episodes]:
    """Several ``collect`` calls as one VMAS batch: request i (seeds [S_i, M_i], roles) gets the Episodes
    [S_i, M_i, ...] that ``collect`` alone gives it. Each request's roles act on their own episodes only, so what
    one request's policies and demonstrators compute does not depend on the requests beside it."""
    parts = []
    for seeds, roles in requests:
        if seeds.dim() != 2:
            raise ValueError(f"seeds must be [S, M], got shape {tuple(seeds.shape)}")
        parts.append((seeds, roles if isinstance(roles, Roles) else Roles(others=roles)))
    N = task.n_agents
    sizes = [seeds.numel() for seeds, _ in parts]
    B = sum(sizes)
    clock = time.perf_counter()
    all_seeds = torch.cat([seeds.reshape(-1) for seeds, _ in parts]).tolist()
    rollout = Rollout(task, env if env is not None else make_env(task, B, device), all_seeds, probe)
    for seeds, roles in parts:
        roles.start(seeds)
    ROLLOUT_SECONDS["resets"] += time.perf_counter() - clock
    with torch.no_grad():
        while not rollout.finished:
            clock = time.perf_counter()
            answers, offset = [], 0
            for (seeds, roles), size in zip(parts, sizes):
                obs = rollout.obs[offset : offset + size].reshape(*seeds.shape, N, -1)
                answers.append(roles.act(obs, rollout.t))
                offset += size
            joined = [torch.cat([a[k].reshape(size, *a[k].shape[2:]) for a, size in zip(answers, sizes)])
                      for k in range(4)]
            stepped = time.perf_counter()
            ROLLOUT_SECONDS["acting"] += stepped - clock
            rollout.step(*joined)
            ROLLOUT_SECONDS["stepping and recording"] += time.perf_counter() - stepped
    ROLLOUT_BATCHES.append((B, rollout.t))
    episodes, out, offset = rollout.episodes(1), [], 0
    for (seeds, _), size in zip(parts, sizes):
        out.append(episodes.part(offset, size, seeds.shape[0]))
        offset += size
    return out


def zero_actor(task: Task) -> Actor:
    """Every agent stands still (the paper's no-op agents)."""
    return lambda obs: torch.zeros(*obs.shape[:-1], task.action_dim)


def random_actor(task: Task, generators: Union[torch.Generator, list]) -> Actor:
    """Uniform random actions within the task's bounds (the paper's random agents and the score's 0).

    ``generators``: one generator for the whole batch, or one per group (per training seed, obs [S, ...]), so
    that what a group draws does not depend on the groups beside it.
    """
    low = task.bounds.low  # [A], or [N, A] where the agents differ; the rollout zeroes any padding
    span = task.bounds.high - low

    def act(obs: torch.Tensor) -> torch.Tensor:
        shape = (*obs.shape[:-1], task.action_dim)
        if isinstance(generators, torch.Generator):
            u = torch.rand(shape, generator=generators)
        else:
            if len(generators) != obs.shape[0]:
                raise ValueError(f"{len(generators)} generators for {obs.shape[0]} groups")
            u = torch.stack([torch.rand(shape[1:], generator=g) for g in generators])
        return u * span + low

    return act
