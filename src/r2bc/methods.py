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
from r2bc.collect import Actor, collect, mix, random_actor, zero_actor
from r2bc.evaluate import TRAIN_NAMESPACE
from r2bc.fit import FitSettings, fit
from r2bc.policies import DECENTRALIZED, JOINT, Team
from r2bc.tasks import Task, episode_seed
from r2bc.timing import timed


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


def start(ctx: Context) -> dict:
    """The initial state of every method: no demonstrations yet (the caller makes freshly initialised policies)."""
    S, T, N, A = len(ctx.seeds), ctx.task.horizon, ctx.task.n_agents, ctx.task.action_dim
    return {"demos": 0, "round": 0, "fits": 0, "buffer": Demos.empty(S, T, N, ctx.obs_dim, A).state_dict()}


def _refit(ctx: Context, state: dict, team: Team, buffer: Demos) -> dict:
    with timed("fitting"):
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
    demonstrated = _round_robin(ctx, M)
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


def _round_episodes(ctx: Context, state: dict, target: int) -> tuple[range, int]:
    """The episodes of the rounds from ``state['round']`` up to ``target`` demonstrations, and the new round."""
    N = ctx.task.n_agents
    rounds = max(1, (target - state["demos"]) // N)
    return range(state["round"] * N, (state["round"] + rounds) * N), state["round"] + rounds


def _round_robin(ctx: Context, M: int) -> torch.Tensor:
    """[S, M, N]: episode m of a batch of whole rounds demonstrates agent m mod N."""
    N = ctx.task.n_agents
    return (torch.arange(M)[:, None] % N == torch.arange(N)[None, :]).expand(len(ctx.seeds), M, N)


def _noise(state: dict, salt: int) -> torch.Generator:
    """The random stream of one step of a method: fixed by the round, so a resumed run draws the same."""
    return torch.Generator().manual_seed(salt * 1_000_003 + state["round"])


def _offline(others: str):
    def advance(ctx: Context, state: dict, team: Team, target: int) -> dict:
        """Offline R2BC: round-robin demonstrations while the other agents stand still (no-op) or act uniformly
        at random; no policy is updated while collecting, so every round up to ``target`` is one batch and the
        policies are fit once on all of it (warm-started from the previous evaluation point's fit)."""
        episodes, c = _round_episodes(ctx, state, target)
        demonstrated = _round_robin(ctx, len(episodes))
        gen = _noise(state, 11)
        other = zero_actor(ctx.task) if others == "noop" else random_actor(ctx.task, gen)
        batch = collect(ctx.task, ctx.train_seeds(episodes), mix(demonstrated, ctx.expert, other),
                        labeller=ctx.expert, keep=demonstrated)
        buffer = Demos.from_state_dict(state["buffer"]).add(batch)
        return _refit(ctx, {**state, "round": c, "demos": c * ctx.task.n_agents}, team, buffer)

    return advance


def _require_relabelling(ctx: Context, method: str) -> None:
    """DAgger and DART label states the demonstrator did not choose to visit: a human at the controls, who can
    only act now, cannot do that (DESIGN.md: a demonstrator says so with ``can_relabel``)."""
    if not getattr(ctx.expert, "can_relabel", False):
        raise ValueError(f"{method} needs a demonstrator that can label any state (can_relabel); "
                         f"{type(ctx.expert).__name__} cannot")


def _advance_dagger(ctx: Context, state: dict, team: Team, target: int) -> dict:
    """DAgger with the joint oracle (Ross et al., 2011). A round is N joint episodes (the episodes of an R2BC
    round). In round r each step is driven by the expert with probability beta_r = DAGGER_BETA**r and by the
    learned joint policy otherwise; the expert relabels every visited state for every agent; the data are
    aggregated across rounds and the policy refit after every round."""
    _require_relabelling(ctx, "DAgger")
    N = ctx.task.n_agents
    episodes, c = _round_episodes(ctx, state, min(target, state["demos"] + N))
    beta = DAGGER_BETA ** state["round"]
    gen = _noise(state, 13)

    def actor(obs):
        expert_drives = torch.rand(obs.shape[:2], generator=gen) < beta  # [S, M]: the whole team at once
        return torch.where(expert_drives[..., None, None], ctx.expert(obs), team.act(obs))

    batch = collect(ctx.task, ctx.train_seeds(episodes), actor, labeller=ctx.expert)
    buffer = Demos.from_state_dict(state["buffer"]).add(batch)
    return _refit(ctx, {**state, "round": c, "demos": c * N}, team, buffer)


def _advance_dart(ctx: Context, state: dict, team: Team, target: int) -> dict:
    """DART with the joint oracle (Laskey et al., 2017). A round is N joint episodes. The expert drives every
    agent with Gaussian noise N(0, diag(sigma2)) added to its actions; the stored labels are its clean
    actions. After each refit, sigma2 is re-estimated as the refitted learner's squared error against the
    expert on the states of the round just collected (per action dimension); round 0 is noise-free."""
    _require_relabelling(ctx, "DART")
    N = ctx.task.n_agents
    episodes, c = _round_episodes(ctx, state, min(target, state["demos"] + N))
    sigma = state.get("dart_sigma2", torch.zeros(ctx.task.action_dim)).sqrt()
    gen = _noise(state, 17)
    actor = lambda obs: ctx.expert(obs) + sigma * torch.randn(*obs.shape[:-1], ctx.task.action_dim, generator=gen)
    batch = collect(ctx.task, ctx.train_seeds(episodes), actor, labeller=ctx.expert)
    buffer = Demos.from_state_dict(state["buffer"]).add(batch)
    state = _refit(ctx, {**state, "round": c, "demos": c * N}, team, buffer)
    visited = batch.keep  # [S, M, T, N]
    error = (team.act(batch.obs.flatten(1, 2)).view_as(batch.label) - batch.label)[visited]
    return {**state, "dart_sigma2": (error**2).mean(0)}


DAGGER_BETA = 0.5
"""DAgger's mixing decays as beta_r = 0.5 ** r: round 0 is pure expert, as in Ross et al.'s experiments."""

METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method("r2bc", DECENTRALIZED, _advance_r2bc,
               "Round-Robin BC: one agent demonstrated per episode, the others act with their current policies"),
        Method("jbc", JOINT, _advance_joint_bc,
               "Joint BC: one centralized network on joint expert demonstrations"),
        Method("dec_jbc", DECENTRALIZED, _advance_joint_bc,
               "Decentralized JBC: the same joint demonstrations, one network per agent"),
        Method("dagger", JOINT, _advance_dagger,
               "DAgger, joint oracle: beta-mixed learner drives, expert relabels every visited state"),
        Method("dart", JOINT, _advance_dart,
               "DART, joint oracle: expert drives with noise fit to the learner's error, clean labels"),
        Method("offline_noop", DECENTRALIZED, _offline("noop"),
               "Offline R2BC: round-robin demonstrations, the other agents stand still, one fit"),
        Method("offline_random", DECENTRALIZED, _offline("random"),
               "Offline R2BC: round-robin demonstrations, the other agents act at random, one fit"),
        Method("central_r2bc", JOINT, _advance_r2bc,
               "Centralized R2BC: one joint network acts for the others, loss masked to the demonstrated agent"),
    ]
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}")
    return METHODS[name]
