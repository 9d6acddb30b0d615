"""Whole batched episodes: the study's way of running the one rollout (r2bc.rollout).

Every method of the paper collects data the same way: batched episodes in which ``Roles`` say who drives and
who labels each agent of each episode, and which labels are stored. Methods differ only in the roles they pass.

Batch layout used throughout r2bc: episodes are indexed [S, M] — S groups (training seeds, each with its own
learned policies) of M episodes each — and agents by N. A VMAS env of S*M episodes runs them all at once.
"""

from __future__ import annotations

from typing import Callable, Optional, Union

import torch
from vmas.simulator.environment import Environment

from r2bc.rollout import Actor, Episodes, Roles, Rollout
from r2bc.tasks import Task, make_env

__all__ = ["Actor", "Episodes", "Roles", "collect", "zero_actor", "random_actor"]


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
    if seeds.dim() != 2:
        raise ValueError(f"seeds must be [S, M], got shape {tuple(seeds.shape)}")
    if not isinstance(roles, Roles):
        roles = Roles(others=roles)
    S, M = seeds.shape
    N = task.n_agents
    rollout = Rollout(task, env if env is not None else make_env(task, S * M, device), seeds.reshape(-1).tolist(), probe)
    roles.start(seeds)
    with torch.no_grad():
        while not rollout.finished:
            obs = rollout.obs.reshape(S, M, N, -1)
            action, label, keep, driven = roles.act(obs, rollout.t)
            rollout.step(action.reshape(S * M, N, -1), label.reshape(S * M, N, -1), keep.reshape(S * M, N),
                         driven.reshape(S * M, N))
    return rollout.episodes(S)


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
