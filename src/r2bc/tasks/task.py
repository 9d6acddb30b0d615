"""What a task is: a VMAS scenario with the settings r2bc uses for it, its action bounds and its success.

The episode return (defined once, used everywhere — expert training reports, evaluation, normalization):
    the sum over steps t = 0 .. T-1 of the team reward (the mean over agents of each agent's VMAS reward),
    counting steps up to and including the first step whose ``done`` is true and nothing after it.
VMAS keeps simulating and paying rewards after ``done`` (balance's random policy would score -203 instead of
about -9.6 because the -10 fall penalty keeps arriving), so the mask matters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Optional

import torch

from r2bc.scaling import Bounds

#: Horizon of every task: BenchMARL's VMAS configs use max_steps 100 for all four.
HORIZON = 100
#: VMAS's world step for these scenarios (their default dt): the control period, 10 Hz.
CONTROL_PERIOD = 0.1


def success_on_done(scenario) -> torch.Tensor:
    return scenario.done()


def balance_success(scenario) -> torch.Tensor:
    # balance's done() also fires when the package or the line falls; success is the package on its goal.
    return scenario.world.is_overlapping(scenario.package, scenario.package.goal) & ~scenario.on_the_ground


def buzz_wire_success(scenario) -> torch.Tensor:
    # buzz_wire's done() also fires on any collision; success is the ball at its goal (VMAS's own 0.01).
    return torch.linalg.vector_norm(scenario.ball.state.pos - scenario.goal.state.pos, dim=-1) <= 0.01


def goal_distance(scenario) -> Optional[torch.Tensor]:
    """How far the task is from done [B] (VMAS units): the packages' (balance, transport, block pushing) or the
    ball's (buzz wire) distance to their goal, else the agents' mean distance to their own goals (navigation);
    None for a scenario with no goals. The normalized score saturates where a policy that does not fail lands
    near the expert (buzz wire); this, with success, is what still separates methods there."""
    norm = lambda a, b: torch.linalg.vector_norm(a.state.pos - b.state.pos, dim=-1)
    packages = getattr(scenario, "packages", None) or ([scenario.package] if hasattr(scenario, "package") else [])
    if packages and all(getattr(p, "goal", None) is not None for p in packages):
        return torch.stack([norm(p, p.goal) for p in packages]).mean(0)
    if getattr(scenario, "ball", None) is not None and getattr(scenario, "goal", None) is not None:
        return norm(scenario.ball, scenario.goal)
    agents = scenario.world.agents
    if agents and all(getattr(a, "goal", None) is not None for a in agents):
        return torch.stack([norm(a, a.goal) for a in agents]).mean(0)
    return None


@dataclass(frozen=True)
class Task:
    """A VMAS scenario with the settings r2bc uses for it."""

    name: str
    """The name r2bc uses (``--task``)."""
    scenario: str
    """VMAS scenario name."""
    n_agents: int
    kwargs: dict = field(default_factory=dict)
    """Scenario kwargs passed to ``vmas.make_env`` (n_agents is added for scenarios that take it)."""
    horizon: int = HORIZON
    action_dim: int = 2
    action_low: tuple = (-1.0, -1.0)
    action_high: tuple = (1.0, 1.0)
    """Bounds of each action element, in ``action_units``. The rollout clamps to them, the random baseline draws
    within them, the policies' and the experts' tanh outputs are scaled to them, and demonstrations are fit in
    the unit box they map to (``to_unit``), so that no dimension dominates the loss by its units."""
    action_units: tuple = ("force x (VMAS units)", "force y (VMAS units)")
    controls: str = "holonomic"
    """How a person's stick maps to the action: holonomic (the stick is the force in screen directions, up is
    +y) or forward-turn (stick up is forward velocity, stick left is turning left)."""
    dt: float = CONTROL_PERIOD
    """Seconds of simulated time per step: the control period of a live session."""
    success: Callable = success_on_done
    """scenario -> bool [B]: whether each env is in a success state now. An episode succeeds when this is
    true at some step up to its first ``done``."""
    has_success: bool = True
    """False where nothing can succeed: a VMAS scenario without a done() of its own (flocking) judged by done.
    Its success is shown as n/a, not 0%."""
    passes_n_agents: bool = True
    """buzz_wire has exactly 2 agents and takes no n_agents kwarg."""
    has_heuristic: bool = False
    """Whether VMAS ships a ``HeuristicPolicy`` for the scenario."""
    make_scenario: Optional[Callable] = None
    """() -> a VMAS BaseScenario instance, for r2bc's own scenarios (the robot tasks); None: VMAS's named one."""
    robot: Optional[str] = None
    """The robot profile a robot task is built for (r2bc.tasks.robots.profiles)."""

    def __post_init__(self):
        for name in ("action_low", "action_high", "action_units"):
            if len(getattr(self, name)) != self.action_dim:
                raise ValueError(f"task {self.name}: {name} has {len(getattr(self, name))} entries, action_dim is "
                                 f"{self.action_dim}")
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ValueError(f"task {self.name}: every action_low must be below its action_high")

    @property
    def bounds(self) -> Bounds:
        """The action bounds as tensors, with the scaling to and from the unit box (r2bc.scaling; made once per
        pair of bounds: read them, never write)."""
        return _bounds(tuple(self.action_low), tuple(self.action_high))

    @property
    def unit_bounds(self) -> bool:
        """Every action element is bounded by [-1, 1]: scaling to and from the unit box is the identity."""
        return self.bounds.unit

    def clamp(self, action: torch.Tensor) -> torch.Tensor:
        bounds = self.bounds
        if bounds.unit:
            return action.clamp(-1.0, 1.0)
        return torch.maximum(torch.minimum(action, bounds.high), bounds.low)

    def from_unit(self, u: torch.Tensor) -> torch.Tensor:
        """[-1, 1] per element (a tanh output, a stick) -> the task's action units."""
        return self.bounds.from_unit(u)

    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """The task's action units -> [-1, 1] per element; the inverse of ``from_unit``."""
        return self.bounds.to_unit(action)

    @property
    def episode_seconds(self) -> float:
        return self.horizon * self.dt

    def scenario_kwargs(self) -> dict:
        kwargs = dict(self.kwargs)
        if self.passes_n_agents:
            kwargs["n_agents"] = self.n_agents
        return kwargs


@lru_cache(maxsize=None)
def _bounds(low: tuple, high: tuple) -> Bounds:
    return Bounds(torch.tensor(low), torch.tensor(high))
