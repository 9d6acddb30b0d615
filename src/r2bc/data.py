"""Recorded episodes as tensors: what a rollout returns and every buffer, store and analysis reads.

Kept apart from the rollout (r2bc.rollout) so that what only reads recorded episodes — the buffers, the episode
files, the analyses — imports neither VMAS nor the simulator's code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch


@dataclass(frozen=True)
class Episodes:
    """A batch of recorded episodes. Shapes: S groups, M episodes each, T = horizon steps, N agents.

    obs     [S, M, T, N, O]  each agent's local observation before acting
    action  [S, M, T, N, A]  the action executed (clamped to the task's bounds)
    label   [S, M, T, N, A]  the demonstrator's action in that state (= action where nobody labels)
    keep    [S, M, T, N]     whether the label is stored: the roles' keep-mask, and only while alive
    driven  [S, M, T, N]     whether the demonstrator drove the agent at that step
    alive   [S, M, T]        step t happened before or at the episode's first ``done``
    reward  [S, M, T]        team reward (mean over agents), zero after the first ``done``
    success [S, M]           the task's success condition held at some step up to the first ``done``
    probe   [S, M, T, ...]   what ``collect``'s ``probe`` read from the env before each step (None without one)
    final_distance [S, M]    how far from its goal the task ended (r2bc.tasks.goal_distance, VMAS units, at the
                             first ``done`` or the horizon); None for a task without goals
    """

    obs: torch.Tensor
    action: torch.Tensor
    label: torch.Tensor
    keep: torch.Tensor
    driven: torch.Tensor
    alive: torch.Tensor
    reward: torch.Tensor
    success: torch.Tensor
    probe: Optional[torch.Tensor] = None
    final_distance: Optional[torch.Tensor] = None

    def __post_init__(self):
        S, M, T, N, _ = self.obs.shape
        expected = {
            "action": (S, M, T, N),
            "label": (S, M, T, N),
            "keep": (S, M, T, N),
            "driven": (S, M, T, N),
            "alive": (S, M, T),
            "reward": (S, M, T),
            "success": (S, M),
        }
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got[: len(shape)] != shape:
                raise ValueError(f"Episodes.{name} has shape {got}, expected leading dims {shape}")

    def part(self, start: int, size: int, S: int) -> "Episodes":
        """Episodes [start, start + size) of a batch recorded as one group (S = 1), as S groups."""
        def cut(x):
            return None if x is None else x[0, start : start + size].reshape(S, size // S, *x.shape[2:])

        return Episodes(**{name: cut(getattr(self, name)) for name in
                           ("obs", "action", "label", "keep", "driven", "alive", "reward", "success", "probe",
                            "final_distance")})

    @property
    def returns(self) -> torch.Tensor:
        """The episode return [S, M] (see r2bc.tasks for its one definition)."""
        return self.reward.sum(-1)

    @property
    def labelled_steps(self) -> torch.Tensor:
        """Labelled agent-steps kept, per group [S]."""
        return self.keep.sum((1, 2, 3))
