"""Covariate shift, measured: how far the states a learned team visits lie from the states it was taught on.

The paper's future work asks for evidence on covariate shift beyond the train-test loss gap. The measure here
is the energy distance (Székely and Rizzo) between two sets of observations — an agent's demonstration buffer
and the states its team visits at evaluation:

    E(X, Y) = 2 E|X - Y| - E|X - X'| - E|Y - Y'|

zero exactly when the two distributions are the same, with no bandwidth or classifier to choose. Each feature
is standardised by the pooled standard deviation first (an observation mixes positions, velocities and LiDAR
ranges), and each set is subsampled to ``max_points`` (the distance is an average over pairs, so a sample
estimates it without bias). A finite sample of one distribution does not give zero: the *noise floor* is the
distance between two random halves of the taught states themselves, and a shift is only a shift where it
stands clear of it (``Shift.above_floor``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Shift:
    distance: float
    """Energy distance between the taught and the visited states (standardised features)."""
    floor: float
    """The same distance between two random halves of the taught states: what no shift gives, at this size."""
    floor_spread: float
    """Standard deviation of the floor over its repeats."""

    @property
    def above_floor(self) -> bool:
        """The distance stands clear of the floor: above its mean plus three of its standard deviations."""
        return self.distance > self.floor + 3 * self.floor_spread


def _mean_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cdist(a, b).mean()


def energy_distance(x: torch.Tensor, y: torch.Tensor) -> float:
    """E(X, Y) between the rows of ``x`` and ``y`` (same features), as they are (no standardising)."""
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"energy_distance needs two [points, features] sets with the same features, got "
                         f"{tuple(x.shape)} and {tuple(y.shape)}")
    x, y = x.double(), y.double()
    return float(2 * _mean_distance(x, y) - _mean_distance(x, x) - _mean_distance(y, y))


def covariate_shift(taught: torch.Tensor, visited: torch.Tensor, max_points: int = 2000, repeats: int = 5,
                    seed: int = 0) -> Shift:
    """The shift from ``taught`` (e.g. an agent's demonstrated observations) to ``visited`` (the observations
    of the same agent as its team acts at evaluation), with its noise floor; seeded, so the same sets give the
    same numbers."""
    if len(taught) < 4 or len(visited) < 2:
        raise ValueError(f"covariate_shift needs at least 4 taught and 2 visited states, got {len(taught)} and "
                         f"{len(visited)}")
    generator = torch.Generator().manual_seed(seed)

    def sample(points: torch.Tensor, n: int) -> torch.Tensor:
        return points[torch.randperm(len(points), generator=generator)[:n]]

    taught, visited = taught.reshape(len(taught), -1).double(), visited.reshape(len(visited), -1).double()
    scale = torch.cat([taught, visited]).std(dim=0).clamp_min(1e-8)  # pooled: one yardstick for both sets
    taught, visited = taught / scale, visited / scale
    # the floor compares halves of the taught set, so the distance itself is taken at half size too: the same
    # number of points on each side, the same finite-sample bias
    half = min(len(taught) // 2, max_points)
    distance = energy_distance(sample(taught, half), sample(visited, half))
    floors = []
    for _ in range(repeats):
        shuffled = sample(taught, 2 * half)
        floors.append(energy_distance(shuffled[:half], shuffled[half:]))
    floors = torch.tensor(floors, dtype=torch.float64)
    return Shift(distance, float(floors.mean()), float(floors.std()) if repeats > 1 else 0.0)


def agent_shifts(buffer_obs: torch.Tensor, buffer_keep: torch.Tensor, visited_obs: torch.Tensor,
                 visited_alive: torch.Tensor, max_points: int = 1000) -> list[list[Shift]]:
    """Every training seed's and agent's shift ``[S][N]``: its demonstrated observations (buffer obs
    [S, E, T, N, O] where keep [S, E, T, N]) against its observations as its team acts at evaluation
    (obs [S, M, T, N, O] where alive [S, M, T]). An agent taught fewer than 4 steps has no shift (None)."""
    S, N = buffer_obs.shape[0], buffer_obs.shape[3]
    out = []
    for s in range(S):
        row = []
        for n in range(N):
            taught = buffer_obs[s, :, :, n][buffer_keep[s, :, :, n]]
            visited = visited_obs[s, :, :, n][visited_alive[s]]
            row.append(covariate_shift(taught, visited, max_points, seed=s * 1009 + n) if len(taught) >= 4
                       else None)
        out.append(row)
    return out
