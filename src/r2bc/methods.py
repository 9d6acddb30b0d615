"""The paper's methods, each a short schedule over the one rollout loop (collect) and the one fit.

A method is ``start`` (its initial state) and ``advance`` (collect and fit until the next evaluation point or
the next policy update, whichever comes first). The run loop (r2bc.run) evaluates, records and checkpoints
between two calls, so every method resumes after a kill from its last state and ends where it would have.

State is a plain dict of tensors and numbers: ``demos`` (episodes used so far), ``round``, ``fits``,
``team`` (the learned policies) and ``buffer`` (r2bc.buffer.Demos state).

Training episodes of seed s draw their initial states from ``episode_seed(TRAIN_NAMESPACE, s, e)`` where e is
the episode's index in that seed's demonstration sequence — the same for every method, so R2BC's e-th episode
and JBC's e-th episode start from the same state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch

from r2bc.buffer import Demos
from r2bc.collect import Actor, collect, mix
from r2bc.evaluate import TRAIN_NAMESPACE
from r2bc.fit import FitSettings, fit
from r2bc.policies import DECENTRALIZED, JOINT, Team
from r2bc.tasks import Task, episode_seed


@dataclass
class Context:
    """Everything a method needs that is not its state."""

    task: Task
    expert: Actor
    seeds: list[int]
    obs_dim: int
    budget: int
    """Demonstration episodes per training seed."""
    k: int = 1
    hidden: tuple[int, ...] = (64, 64)
    fit_settings: FitSettings = FitSettings()
    cache: dict = field(default_factory=dict)
    """Work shared between methods of one run (JBC and Dec-JBC use the same joint demonstrations)."""

    def new_team(self, kind: str) -> Team:
        return Team(kind, self.seeds, self.task.n_agents, self.obs_dim, self.task.action_dim, self.hidden)

    def train_seeds(self, episodes: range) -> torch.Tensor:
        """Initial-state seeds [S, len(episodes)] of the given demonstration episodes of every training seed."""
        return torch.tensor([[episode_seed(TRAIN_NAMESPACE, s, e) for e in episodes] for s in self.seeds])


@dataclass(frozen=True)
class Method:
    name: str
    team_kind: str
    advance: Callable[[Context, dict, Team, int], dict]
    """(ctx, state, team, target demos) -> new state; ``team`` holds the state's policies and is updated."""
    description: str


def _start(ctx: Context) -> dict:
    S, T, N, A = len(ctx.seeds), ctx.task.horizon, ctx.task.n_agents, ctx.task.action_dim
    return {"demos": 0, "round": 0, "fits": 0, "buffer": Demos.empty(S, T, N, ctx.obs_dim, A).state_dict()}


def _refit(ctx: Context, state: dict, team: Team, buffer: Demos) -> dict:
    fit(team, buffer, ctx.fit_settings, fit_index=state["fits"])
    return {**state, "fits": state["fits"] + 1, "buffer": buffer.state_dict()}


def _advance_r2bc(ctx: Context, state: dict, team: Team, target: int) -> dict:
    """Algorithm 1. Round c demonstrates agents 0..N-1 in turn, one episode each, while the other agents act
    with their current policies; after round c every policy is refit if c mod k == 0.

    The rounds up to the next refit (or to ``target``) use fixed policies, so their episodes are independent
    and run as one VMAS batch, for all training seeds at once: episode m of the batch is round
    ``round + m // N`` demonstrating agent ``m % N``.
    """
    N, k = ctx.task.n_agents, ctx.k
    first = c = state["round"]
    while True:
        c += 1
        if (c - 1) % k == 0 or c * N >= target:
            break
    episodes = range(first * N, c * N)
    M = len(episodes)
    demonstrated = (torch.arange(M)[:, None] % N == torch.arange(N)[None, :]).expand(len(ctx.seeds), M, N)
    actor = mix(demonstrated, ctx.expert, team.act)
    batch = collect(ctx.task, ctx.train_seeds(episodes), actor, labeller=ctx.expert, keep=demonstrated)
    buffer = Demos.from_state_dict(state["buffer"]).add(batch)
    state = {**state, "round": c, "demos": c * N, "buffer": buffer.state_dict()}
    if (c - 1) % k == 0:
        state = _refit(ctx, state, team, buffer)
    return state


def _joint_demos(ctx: Context, n_episodes: int) -> Demos:
    """The expert's joint demonstrations, episodes 0..n_episodes-1 of every seed (collected once per run)."""
    cached = ctx.cache.get("joint_demos")
    if cached is None or cached.n_episodes < n_episodes:
        batch = collect(ctx.task, ctx.train_seeds(range(n_episodes)), ctx.expert)
        S, T, N, A = len(ctx.seeds), ctx.task.horizon, ctx.task.n_agents, ctx.task.action_dim
        cached = ctx.cache["joint_demos"] = Demos.empty(S, T, N, ctx.obs_dim, A).add(batch)
    return cached.first(n_episodes)


def _advance_joint_bc(ctx: Context, state: dict, team: Team, target: int) -> dict:
    """Joint BC (and its decentralized variant): the expert drives every agent and every label is kept; the
    policies are fit on the first ``target`` joint demonstrations, warm-started from the previous fit."""
    buffer = _joint_demos(ctx, ctx.budget).first(target)
    state = {**state, "demos": target, "round": target}
    return _refit(ctx, state, team, buffer)


METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method("r2bc", DECENTRALIZED, _advance_r2bc,
               "Round-Robin BC: one agent demonstrated per episode, the others act with their current policies"),
        Method("jbc", JOINT, _advance_joint_bc,
               "Joint BC: one centralized network on joint expert demonstrations"),
        Method("dec_jbc", DECENTRALIZED, _advance_joint_bc,
               "Decentralized JBC: the same joint demonstrations, one network per agent"),
    ]
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}")
    return METHODS[name]


def start(ctx: Context) -> dict:
    """The initial state of every method: no demonstrations, freshly initialised policies (set by the caller)."""
    return _start(ctx)
