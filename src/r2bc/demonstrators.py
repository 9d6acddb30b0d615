"""Demonstrators: who shows an agent what to do.

A demonstrator acts for the agents it drives, on their local observations; it says whether it can label a
state it did not choose to visit (``can_relabel``: DAgger and DART need that, R2BC does not); and it has a name
that run folders and sessions record. The rollout asks it once per step and uses that answer as both the
executed action and the label, because a person at the controls acts once per tick and cannot be asked twice.

Kinds:
    ExpertDemonstrator      a synthetic expert (a shipped or given MAPPO checkpoint); can relabel
    HeuristicDemonstrator   the task's scripted policy (r2bc.tasks.heuristics); can relabel
    Person                  a person in the studio: the latest input per agent, set by the server; cannot relabel
    SimulatedPerson         another demonstrator seen through human-like imperfections (reaction delay, stick
                            noise, limited attention when driving several agents); cannot relabel. It drives the
                            batched rollout at batch speed and the studio through the page's own messages, and
                            gives the same demonstrations both ways (its noise is a hash of the episode, the
                            step and the agent, not a stream that depends on the batch).

Shapes: obs [..., N, O], drives [..., N] bool -> actions [..., N, A]; the leading dims are the rollout's episode
layout ([S, M] in r2bc.collect, [1, 1] in a live session). Agents a demonstrator does not drive get zeros.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional

import torch

from r2bc.randomness import hash_normal, hash_uniform
from r2bc.tasks import Task
from r2bc.tasks.heuristics import heuristic_actor


class Demonstrator:
    """The protocol every demonstrator follows (see the module docstring)."""

    name: str = "demonstrator"
    can_relabel: bool = False

    def start(self, keys: torch.Tensor) -> None:
        """New episodes begin; ``keys`` [...] identifies each one (its initial-state seed). Stateful
        demonstrators (a simulated person's reaction delay) reset here."""

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"name": self.name, "can_relabel": self.can_relabel}


class ExpertDemonstrator(Demonstrator):
    """A synthetic expert: a network over each agent's local observation (r2bc.experts.Expert)."""

    can_relabel = True

    def __init__(self, expert, name: str = "expert"):
        self.expert, self.name = expert, name

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        """Its actions where ``drives`` (zeros elsewhere: nobody reads them). Each training seed's rows (obs
        [S, M, N, O]) a matmul of their own, so that its labels do not depend on who shares its batch; and only
        the rows it drives — R2BC labels one agent of N per episode — gathered per seed, bitwise the labels of
        all rows (the expert's kernels give a row the same result whatever the rows beside it,
        tests/test_experts.py)."""
        if obs.dim() < 4:
            return self.expert(obs)
        if bool(drives.all()) or self.expert.groups is not None:  # agents that differ: a network per group
            return self.expert.per_group(obs)
        S, width = obs.shape[0], obs.shape[-1]
        rows, wanted = obs.reshape(S, -1, width), drives.reshape(S, -1)
        out = torch.zeros(*obs.shape[:-1], self.expert.action_dim)
        count = int(wanted.sum(1).max())
        if count == 0:
            return out
        # each seed's driven rows first, in order; a seed that drives fewer pads with rows it does not use
        order = torch.argsort((~wanted).to(torch.int8), dim=1, stable=True)[:, :count]
        answer = self.expert.per_group(torch.gather(rows, 1, order[..., None].expand(-1, -1, width)))
        used = torch.gather(wanted, 1, order)
        flat = out.view(S, -1, out.shape[-1])
        flat.scatter_(1, order[..., None].expand(-1, -1, out.shape[-1]), torch.where(used[..., None], answer, 0.0))
        return out


class HeuristicDemonstrator(Demonstrator):
    """The task's scripted policy: VMAS's HeuristicPolicy (navigation, balance, transport) or a robot task's
    controller (r2bc.tasks.heuristics)."""

    can_relabel = True
    name = "heuristic"

    def __init__(self, task: Task):
        self.policy = heuristic_actor(task)
        if self.policy is None:
            raise ValueError(f"VMAS has no heuristic for task {task.name!r}; use --demonstrator expert")

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        return self.policy(obs)


class Person(Demonstrator):
    """A person at the studio's page: the latest command of each agent they drive, set by the server."""

    can_relabel = False  # a person acts now; they cannot be asked what they would have done elsewhere
    name = "person"

    def __init__(self, n_agents: int, action_dim: int):
        self.latest = torch.zeros(n_agents, action_dim)

    def set_input(self, agent: int, action: torch.Tensor) -> None:
        self.latest[agent] = action

    def release(self) -> None:
        """Every stick back to rest (deadman: no fresh input)."""
        self.latest.zero_()

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        return torch.where(drives[..., None], self.latest.expand(*drives.shape, -1), 0.0)


@dataclass(frozen=True)
class Imperfections:
    """How a simulated person differs from the demonstrator behind it. All zero: it is that demonstrator."""

    reaction_delay: float = 0.0
    """Seconds between a state and the stick's response to it (people: about 0.2-0.3 s). Fractions of a step
    blend the two nearest steps' responses; before the first response the stick rests at zero."""
    stick_noise: float = 0.0
    """Standard deviation of Gaussian noise added to each stick axis (stick units: full deflection is 1)."""
    attention: int = 0
    """When driving several agents (joint demonstrations): how many sticks the person attends to at a time
    (the paper's demonstrator "often focused on only 1-2 agents at once"); the others rest at zero. 0: all."""
    attention_period: float = 2.0
    """Seconds between two shifts of attention to another subset of the sticks."""
    seed: int = 0
    """Keys the noise and the attention shifts (with each episode's key, the step and the agent)."""

    def __post_init__(self):
        for name in ("reaction_delay", "stick_noise", "attention_period"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if self.attention < 0:
            raise ValueError(f"attention must be >= 0 (0: every stick), got {self.attention}")
        if self.attention_period == 0:
            raise ValueError("attention_period must be > 0")

    @property
    def any(self) -> bool:
        return bool(self.reaction_delay or self.stick_noise or self.attention)


class SimulatedPerson(Demonstrator):
    """``inner`` seen through ``Imperfections`` (see the module docstring). Deterministic given each episode's
    key: the same demonstrations in a batched rollout and in a live session."""

    can_relabel = False  # it models a person: it acts once per tick, with its delay and its noise

    def __init__(self, inner: Demonstrator, task: Task, imperfections: Imperfections = Imperfections()):
        self.inner, self.task, self.imp = inner, task, imperfections
        self.name = f"simulated person ({inner.name})"
        self.start(torch.zeros((), dtype=torch.long))

    def start(self, keys: torch.Tensor) -> None:
        self.keys = torch.as_tensor(keys, dtype=torch.long)
        self.history: list[torch.Tensor] = []  # the inner demonstrator's responses, newest last
        self.t = 0

    def _past(self, steps_ago: int, like: torch.Tensor) -> torch.Tensor:
        return self.history[-1 - steps_ago] if steps_ago < len(self.history) else torch.zeros_like(like)

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        imp, N, A = self.imp, obs.shape[-2], self.task.action_dim
        now = self.inner.act(obs, torch.ones_like(drives))
        delay = imp.reaction_delay / self.task.dt
        lag, frac = int(math.floor(delay)), delay - math.floor(delay)
        self.history = (self.history + [now])[-(lag + 2):]
        stick = self._past(lag, now)
        if frac > 1e-9:
            stick = (1 - frac) * stick + frac * self._past(lag + 1, now)
        stick = self.task.to_unit(stick)  # noise and the stick's reach are in stick units, whatever the task's
        keys = self.keys[..., None, None]
        agent, dim = torch.arange(N)[:, None], torch.arange(A)
        if imp.stick_noise:
            stick = stick + imp.stick_noise * hash_normal(imp.seed, keys, self.t, agent, dim).float()
        stick = stick.clamp(-1.0, 1.0)  # a stick cannot deflect further than fully
        held = drives
        if imp.attention and imp.attention < N:
            shift = int(self.t * self.task.dt // imp.attention_period)
            score = torch.where(drives, hash_uniform(imp.seed, 0xA77, self.keys[..., None], shift, torch.arange(N)), 2.0)
            rank = score.argsort(-1).argsort(-1)
            held = drives & (rank < imp.attention)
        self.t += 1
        return torch.where(held[..., None], self.task.from_unit(stick), 0.0)

    def describe(self) -> dict:
        return {**super().describe(), "inner": self.inner.describe(), "imperfections": asdict(self.imp)}


@dataclass(frozen=True)
class DemonstratorSpec:
    """What a run folder or a session records about its demonstrator, and what ``build`` makes of it."""

    kind: str = "expert"
    """expert (the task's expert checkpoint), heuristic (VMAS's) or person (in the studio only)."""
    imperfections: Imperfections = Imperfections()

    KINDS = ("expert", "heuristic", "person")

    def __post_init__(self):
        if self.kind not in self.KINDS:
            raise ValueError(f"unknown demonstrator {self.kind!r}; expected one of {', '.join(self.KINDS)}")
        if self.kind == "person" and self.imperfections.any:
            raise ValueError("imperfections are for a simulated person (--demonstrator expert or heuristic); "
                             "a real person brings their own")

    def build(self, task: Task, expert=None) -> Demonstrator:
        """The demonstrator for ``task``; ``expert`` is the loaded expert network (for kind expert)."""
        if self.kind == "person":
            return Person(task.n_agents, task.action_dim)
        if self.kind == "expert":
            if expert is None:
                raise ValueError("an expert demonstrator needs the expert network")
            inner: Demonstrator = ExpertDemonstrator(expert)
        else:
            inner = HeuristicDemonstrator(task)
        return SimulatedPerson(inner, task, self.imperfections) if self.imperfections.any else inner

    def to_json(self) -> dict:
        return {"kind": self.kind, "imperfections": asdict(self.imperfections)}

    @classmethod
    def from_json(cls, d: Optional[dict]) -> "DemonstratorSpec":
        d = d or {}
        return cls(d.get("kind", "expert"), Imperfections(**d.get("imperfections", {})))
