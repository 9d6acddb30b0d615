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
    agent_actions: tuple = ()
    """Agents that differ (VMAS's diff_drive: a differential-drive agent with 2 actions beside a holonomic one
    with 3): one ``(low, high, units)`` per agent, each as long as that agent's actions. Empty: every agent takes
    ``action_dim`` actions within ``action_low``/``action_high``. Where they differ, every team-shaped action
    [..., N, A] is padded to A = ``action_dim`` (the largest agent's); an agent's padding is always 0
    (``clamp`` writes it), is never sent to VMAS and never enters a loss (``action_mask``)."""
    controls: str = "holonomic"
    """How a person's stick maps to the action: holonomic (the stick is the force in screen directions, up is
    +y) or forward-turn (stick up is forward velocity, stick left is turning left)."""
    agent_controls: tuple = ()
    """Each agent's ``controls`` where they differ (diff_drive: forward-turn, then holonomic); empty: all alike."""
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
        if self.agent_actions:
            if len(self.agent_actions) != self.n_agents:
                raise ValueError(f"task {self.name}: agent_actions has {len(self.agent_actions)} entries for "
                                 f"{self.n_agents} agents")
            for i, (low, high, units) in enumerate(self.agent_actions):
                if not len(low) == len(high) == len(units) or not 1 <= len(low) <= self.action_dim:
                    raise ValueError(f"task {self.name}: agent {i}'s low, high and units must have one entry per "
                                     f"action, at most action_dim ({self.action_dim})")
                if any(lo >= hi for lo, hi in zip(low, high)):
                    raise ValueError(f"task {self.name}: agent {i}'s every low must be below its high")

    @property
    def action_sizes(self) -> tuple:
        """How many actions each agent takes."""
        if not self.agent_actions:
            return (self.action_dim,) * self.n_agents
        return tuple(len(low) for low, _, _ in self.agent_actions)

    @property
    def mixed_actions(self) -> bool:
        """Whether the agents' actions differ in size or bounds (``agent_actions``)."""
        return bool(self.agent_actions)

    @property
    def action_mask(self) -> Optional[torch.Tensor]:
        """[N, A] bool: which elements of a padded team action are real (None where no agent is padded)."""
        return _mask(self.action_sizes, self.action_dim) if self.mixed_actions else None

    def controls_of(self, agent: int) -> str:
        """How a person's stick maps to agent ``agent``'s actions (``controls``, per agent where they differ)."""
        return self.agent_controls[agent] if self.agent_controls else self.controls

    def agent_units(self, agent: int) -> tuple:
        """The names of agent ``agent``'s actions."""
        return tuple(self.agent_actions[agent][2]) if self.agent_actions else tuple(self.action_units)

    def agent_bounds(self, agent: int) -> Bounds:
        """One agent's bounds over the padded width A (padding: -1 to 1, the identity)."""
        if not self.agent_actions:
            return self.bounds
        low, high = _padded([self.agent_actions[agent]], self.action_dim)
        return _bounds(low[0], high[0])

    def env_actions(self, action: torch.Tensor) -> list:
        """A team action [B, N, A] -> what VMAS steps with: one [B, size] per agent, the padding left out."""
        return [action[:, i, :size] for i, size in enumerate(self.action_sizes)]

    @property
    def bounds(self) -> Bounds:
        """The action bounds as tensors, with the scaling to and from the unit box (r2bc.scaling; made once per
        pair of bounds: read them, never write): [A], or [N, A] where the agents differ (``agent_actions``), so
        that they broadcast over team actions [..., N, A] either way."""
        if self.agent_actions:
            return _bounds(*_padded(self.agent_actions, self.action_dim))
        return _bounds(tuple(self.action_low), tuple(self.action_high))

    @property
    def unit_bounds(self) -> bool:
        """Every action element is bounded by [-1, 1]: scaling to and from the unit box is the identity."""
        return self.bounds.unit

    def clamp(self, action: torch.Tensor) -> torch.Tensor:
        """Team actions [..., N, A] within each element's bounds; every agent's padding 0."""
        bounds = self.bounds
        if bounds.unit:
            clamped = action.clamp(-1.0, 1.0)
        else:
            clamped = torch.maximum(torch.minimum(action, bounds.high), bounds.low)
        mask = self.action_mask
        return clamped if mask is None else torch.where(mask, clamped, 0.0)

    def from_unit(self, u: torch.Tensor, agent: Optional[int] = None) -> torch.Tensor:
        """[-1, 1] per element (a tanh output, a stick) -> the task's action units: team actions [..., N, A], or
        one agent's [..., A] when ``agent`` is given."""
        return (self.bounds if agent is None else self.agent_bounds(agent)).from_unit(u)

    def to_unit(self, action: torch.Tensor, agent: Optional[int] = None) -> torch.Tensor:
        """The task's action units -> [-1, 1] per element; the inverse of ``from_unit``."""
        return (self.bounds if agent is None else self.agent_bounds(agent)).to_unit(action)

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


def _padded(agent_actions, width: int) -> tuple:
    """Per-agent (low, high, units) -> nested (low, high) tuples [N][width], the padding at -1 and 1."""
    pad = lambda values, fill: tuple(float(v) for v in values) + (fill,) * (width - len(values))
    return (tuple(pad(lo, -1.0) for lo, _, _ in agent_actions), tuple(pad(hi, 1.0) for _, hi, _ in agent_actions))


@lru_cache(maxsize=None)
def _mask(sizes: tuple, width: int) -> torch.Tensor:
    return torch.arange(width) < torch.tensor(sizes)[:, None]
