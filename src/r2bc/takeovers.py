"""Takeovers: a supervisor drives one robot for a few seconds while the others keep their policies.

The paper's deployments allow 0, 1 or 2 takeovers of 3 s each, of a robot that looks stuck (section VI). The
same budget and the same rule serve the studio's watch-and-intervene mode (a person holding RB / Shift), the
person supervising a deployment from the page, and the scripted supervisor of ``r2bc deploy``:

- a budget of ``count`` takeovers of at most ``seconds`` each (``TakeoverBudget``), enforced here, never by a
  page;
- one takeover at a time; it starts on a fresh press — the supervisor asks for a robot after having asked for
  none — while the budget lasts, so one long hold spends one takeover, not the whole budget;
- it ends when the supervisor lets go, when its input goes stale (the deadman), or when its seconds run out;
- each one is recorded (``Takeover``): which robot, the ticks it started and ended at, how long, why it ended.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Optional


@dataclass(frozen=True)
class TakeoverBudget:
    count: int = 2
    """Takeovers allowed (per episode, or per deployment)."""
    seconds: float = 3.0
    """... each lasting at most this long."""

    def __post_init__(self):
        if not (isinstance(self.count, int) and self.count >= 0) or not (
                self.seconds > 0 and math.isfinite(self.seconds)):
            raise ValueError(f"the takeover budget needs a count >= 0 and seconds > 0, got {self.count} x "
                             f"{self.seconds} s")

    def ticks(self, period: float) -> int:
        """Control periods one takeover may last."""
        return round(self.seconds / period)


@dataclass
class Takeover:
    """One takeover, as logs and episode records keep it."""

    id: int
    robot: int
    start_step: int
    """The first tick the supervisor drove the robot."""
    by: str = ""
    """Who took over: "person" (at a page) or "scripted"."""
    end_step: Optional[int] = None
    """The first tick the robot was back on its policy."""
    seconds: Optional[float] = None
    ended: str = ""
    """Why it ended: released, no input, its seconds ran out, the episode ended."""
    progress: Optional[float] = None
    """The scripted supervisor: the robot's progress over its window when it was taken over (m)."""

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class Takeovers:
    """The takeovers of one episode or one deployment under ``budget`` (module docstring)."""

    budget: TakeoverBudget
    period: float
    """Seconds per control tick."""
    active: Optional[Takeover] = None
    used: list[Takeover] = field(default_factory=list)
    _released: bool = True

    @property
    def left(self) -> int:
        """Takeovers not yet started."""
        return self.budget.count - len(self.used) - (self.active is not None)

    def seconds_left(self, tick: int) -> Optional[float]:
        """Of the takeover in progress, after the tick ``tick``; None when there is none."""
        if self.active is None:
            return None
        return round(max(0.0, self.budget.seconds - (tick + 1 - self.active.start_step) * self.period), 2)

    def update(self, tick: int, wanted: Optional[int], stale: bool = False, by: str = "",
               progress: Optional[float] = None) -> Optional[int]:
        """The robot the supervisor drives at ``tick``, or None.

        ``wanted``: the robot the supervisor asks for now (held button and selected robot; None: let go);
        ``stale``: its input is older than the deadman. A takeover in progress keeps its robot."""
        if self.active is not None:
            why = ("released" if wanted is None else "no input" if stale else
                   "its seconds ran out" if tick - self.active.start_step >= self.budget.ticks(self.period) else None)
            if why is None:
                return self.active.robot
            self.end(tick, why)
        if wanted is None:
            self._released = True
        elif self._released and not stale and self.left > 0:
            self.active = Takeover(id=len(self.used), robot=wanted, start_step=tick, by=by, progress=progress)
            self._released = False
            return wanted
        return None

    def end(self, tick: int, why: str) -> None:
        """End the takeover in progress (if any) before ``tick``."""
        if self.active is None:
            return
        it, self.active = self.active, None
        it.end_step, it.ended = tick, why
        it.seconds = round((tick - it.start_step) * self.period, 2)
        self.used.append(it)

    def records(self) -> list[dict]:
        return [t.to_json() for t in self.used]
