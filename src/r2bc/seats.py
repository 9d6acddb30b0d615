"""A studio session's schedule with K teacher seats (``r2bc teach --teachers K``).

Algorithm 1's schedule (r2bc.methods.Schedule) with one teacher per seat: in demonstration episode e, seat j
drives agent ``seat_drives(N, K, e)[j]`` (r2bc.turns: a round is ⌈N/K⌉ episodes in which every agent is
demonstrated once; -1: the seat sits that episode out), the agents no seat drives act with their current
policies, and every policy is refit after every k-th round. With one seat it is Algorithm 1 itself, episode
for episode. A session counts episodes, so a round is ⌈N/K⌉ of them (``r2bc train --teachers K`` counts the N
agent-demonstrations of a round instead: the same episodes, the same refits).
"""

from __future__ import annotations

from dataclasses import dataclass

from r2bc.methods import Schedule
from r2bc.turns import episodes_per_round, seat_drives


@dataclass(frozen=True)
class SeatSchedule(Schedule):
    teachers: int = 1

    def __post_init__(self):
        super().__post_init__()
        if self.teachers != 1:
            if not self.round_robin:
                raise ValueError("several teachers each drive one robot: --teachers needs --mode round-robin")
            seat_drives(self.n_agents, self.teachers, 0)  # checks 1 <= teachers <= N

    @property
    def per_round(self) -> int:
        """Episodes in one round."""
        return episodes_per_round(self.n_agents, self.teachers) if self.round_robin else 1

    def seats(self, episode: int) -> tuple[int, ...]:
        """The agent each seat drives in demonstration ``episode`` (-1: none); () with one teacher."""
        return tuple(seat_drives(self.n_agents, self.teachers, episode)) if self.teachers > 1 else ()

    def drives(self, episode: int) -> tuple[int, ...]:
        if self.teachers == 1:
            return super().drives(episode)
        return tuple(a for a in self.seats(episode) if a >= 0)
