"""Demonstration buffers.

``Buffers`` holds the recorded episodes of S training seeds with the keep-mask of r2bc.collect, so one object is
every agent's buffer at once: agent n's buffer D_n of seed s (paper section IV) is the set of steps where
``keep[s, :, :, n]`` is true, and ``agent_buffer(s, n)`` returns it. Episodes are only ever appended, so an
episode keeps its index, and with it its train/validation split, across refits.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from r2bc.data import Episodes


@dataclass
class Buffers:
    """obs [S, E, T, N, O], label [S, E, T, N, A], keep [S, E, T, N] (E episodes so far per seed)."""

    obs: torch.Tensor
    label: torch.Tensor
    keep: torch.Tensor

    @classmethod
    def empty(cls, S: int, T: int, N: int, O: int, A: int) -> "Buffers":
        return cls(torch.zeros(S, 0, T, N, O), torch.zeros(S, 0, T, N, A), torch.zeros(S, 0, T, N, dtype=torch.bool))

    def __post_init__(self):
        if self.obs.shape[:4] != self.label.shape[:4] or self.obs.shape[:4] != self.keep.shape:
            raise ValueError(f"Buffers shapes disagree: obs {tuple(self.obs.shape)}, label {tuple(self.label.shape)}, "
                             f"keep {tuple(self.keep.shape)}")

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[1]

    def add(self, episodes: Episodes) -> "Buffers":
        """A new Buffers with ``episodes`` [S, M, ...] appended (M more episodes per seed)."""
        return Buffers(torch.cat([self.obs, episodes.obs], 1), torch.cat([self.label, episodes.label], 1),
                     torch.cat([self.keep, episodes.keep], 1))

    def first(self, n_episodes: int) -> "Buffers":
        """The first ``n_episodes`` episodes of every seed."""
        return Buffers(self.obs[:, :n_episodes], self.label[:, :n_episodes], self.keep[:, :n_episodes])

    def agent_buffer(self, seed_index: int, agent: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Agent ``agent``'s buffer of seed ``seed_index``: (obs [K, O], label [K, A])."""
        mask = self.keep[seed_index, :, :, agent]
        return self.obs[seed_index, :, :, agent][mask], self.label[seed_index, :, :, agent][mask]

    def labelled_steps(self) -> torch.Tensor:
        """Labelled agent-steps per seed [S]."""
        return self.keep.sum((1, 2, 3))

    def state_dict(self) -> dict:
        return {"obs": self.obs, "label": self.label, "keep": self.keep}

    @classmethod
    def from_state_dict(cls, state: dict) -> "Buffers":
        return cls(state["obs"], state["label"], state["keep"])
