"""A task's scripted policy: VMAS's ``HeuristicPolicy``, or r2bc's controller for a robot task.

VMAS ships one for navigation, balance and transport (not buzz_wire). The navigation one is a CLF-QP solved
with cvxpylayers (an optional install); it ignores the LiDAR, so its agents collide.
"""

from __future__ import annotations

import importlib
from typing import Callable, Optional

import torch

from r2bc.tasks.robots.heuristics import robot_heuristic
from r2bc.tasks.task import Task


def heuristic_actor(task: Task) -> Optional[Callable[[torch.Tensor], torch.Tensor]]:
    """obs [..., N, O] -> the heuristic's actions [..., N, A], or None where there is none (the robot tasks use
    r2bc's own scripted controllers, r2bc.tasks.robots.heuristics)."""
    if task.robot is not None:
        return robot_heuristic(task)
    if not task.has_heuristic:
        return None
    module = importlib.import_module(f"vmas.scenarios.{task.scenario}")
    policy = module.HeuristicPolicy(continuous_action=True)

    def act(obs: torch.Tensor) -> torch.Tensor:
        flat = obs.reshape(-1, task.n_agents, obs.shape[-1])
        actions = [policy.compute_action(flat[:, i], u_range=1.0) for i in range(task.n_agents)]
        return torch.stack(actions, 1).reshape(*obs.shape[:-1], task.action_dim)

    return act
