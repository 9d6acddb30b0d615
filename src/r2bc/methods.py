"""The paper's methods, each a short schedule over the one rollout loop (collect) and the one fit.

A method starts from ``Context.start()`` (a ``MethodState`` with nothing demonstrated) and ``advance``s (collect
and fit until the next evaluation point or the next policy update, whichever comes first). The run loop (r2bc.experiment.run)
evaluates, records and checkpoints between two calls, so every method resumes after a kill from its last state
and ends where it would have.

Algorithm 1's schedule — whose turn it is, when every policy is refit — is ``Schedule``, defined once here: the
round-robin methods follow it in batches of rounds, and a studio session (r2bc.session) follows it one live
episode at a time.

Budgets: the round-robin methods (R2BC, centralized and offline R2BC) move in whole rounds of N demonstrations,
one per agent (``Method.unit`` = N); the joint methods move one joint episode at a time. The run loop asks a
method only for targets it can reach exactly, so no method ever runs past its budget.

Randomness: each training seed draws its exploration (DAgger's mixing, DART's noise, offline R2BC's random
others) from its own stream (r2bc.randomness.seed_streams), and DART estimates its noise per seed, so a seed's
result does not depend on which seeds share the batch.

Training episodes of seed s draw their initial states from ``episode_seed(TRAIN_NAMESPACE, s, e)`` where e is
the episode's index in that seed's demonstration sequence — the same for every method, so R2BC's e-th episode
and JBC's e-th episode start from the same state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Optional

import torch

from r2bc.buffer import Buffers
from r2bc.collect import Roles, random_actor, zero_actor
from r2bc.demonstrators import Demonstrator
from r2bc.engine import Collect, Fit, Steps, run_alone
from r2bc.fit import FitSettings
from r2bc.policies import DECENTRALIZED, HIDDEN, JOINT, Team
from r2bc.randomness import per_seed, seed_streams
from r2bc.tasks import TRAIN_NAMESPACE, Task, episode_seed, observation_size

ROUND_ROBIN = "round-robin"
"""Algorithm 1's turn rule: agent e mod N demonstrates episode e."""


@dataclass(frozen=True)
class Schedule:
    """Algorithm 1's schedule (paper section IV): whose turn it is and when every policy is refit.

    Round-robin: episode e is round e // N and demonstrates agent e mod N, while the others act with their
    current policies. Joint (the demonstrator drives every agent, as for JBC): a round is one episode. After
    round c every policy is refit if c mod k == 0 — so after rounds 0, k, 2k, ...
    """

    n_agents: int
    k: int = 1
    """Update frequency."""
    round_robin: bool = True

    def __post_init__(self):
        if self.k < 1:
            raise ValueError(f"k (update frequency) must be >= 1, got {self.k}")

    @property
    def per_round(self) -> int:
        """Demonstrations in one round."""
        return self.n_agents if self.round_robin else 1

    def round_of(self, episode: int) -> int:
        return episode // self.per_round

    def drives(self, episode: int) -> tuple[int, ...]:
        """The agents the demonstrator drives in demonstration ``episode``."""
        return (episode % self.n_agents,) if self.round_robin else tuple(range(self.n_agents))

    def refit_after(self, round_: int) -> bool:
        return round_ % self.k == 0

    def refits_due(self, demos: int) -> int:
        """Refits made once ``demos`` demonstrations are in."""
        return math.ceil((demos // self.per_round) / self.k)

    def demos_for_refit(self, version: int) -> int:
        """Demonstrations refit ``version`` (1-based) trains on."""
        return ((version - 1) * self.k + 1) * self.per_round

    def batch_end(self, first_round: int, target: int) -> int:
        """The round after the last of a batch that starts at ``first_round``: the batch runs up to the next
        refit or to ``target`` demonstrations, whichever comes first (between the two the policies are fixed,
        so the batch's episodes are independent: one VMAS batch)."""
        c = first_round + 1
        while not self.refit_after(c - 1) and c * self.per_round < target:
            c += 1
        return c


@dataclass(frozen=True)
class MethodState:
    """Where a method is: demonstrations given, rounds and refits done, every agent's buffer."""

    buffer: Buffers
    """Every seed's demonstrations so far (r2bc.buffer)."""
    demos: int = 0
    """Demonstration episodes given per training seed."""
    round: int = 0
    fits: int = 0
    dart_sigma2: Optional[torch.Tensor] = None
    """DART: each seed's noise variance per action dimension [S, A], re-estimated after every refit."""
    turns: Optional[dict] = None
    """An adaptive turn rule's own state (r2bc.turns: its ensemble, its choices), checkpointed with the rest."""

    def to_dict(self) -> dict:
        """The checkpoint's form: tensors, numbers and dicts only (``torch.load(weights_only=True)``)."""
        d = {"demos": self.demos, "round": self.round, "fits": self.fits, "buffer": self.buffer.state_dict()}
        if self.dart_sigma2 is not None:
            d["dart_sigma2"] = self.dart_sigma2
        if self.turns is not None:
            d["turns"] = self.turns
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "MethodState":
        return cls(Buffers.from_state_dict(d["buffer"]), d["demos"], d["round"], d["fits"], d.get("dart_sigma2"),
                   d.get("turns"))


@dataclass
class Context:
    """Everything a method needs that is not its state."""

    task: Task
    demonstrator: Demonstrator
    """Who demonstrates (asked once per step; DAgger and DART need one that can relabel)."""
    seeds: list[int]
    budget: int
    """Demonstration episodes per training seed."""
    k: int = 1
    hidden: tuple[int, ...] = HIDDEN
    fit_settings: FitSettings = FitSettings()
    cache: dict = field(default_factory=dict)
    """Work shared between methods of one run (JBC and Dec-JBC use the same joint demonstrations)."""
    expert: Demonstrator | None = None
    """The synthetic expert that labels the evaluation episodes for the loss gap (default: the demonstrator)."""
    device: str = "cpu"
    """Where VMAS simulates and the fits train (``cuda`` on a GPU); policies act and buffers live on the CPU."""
    turns: str = ROUND_ROBIN
    """R2BC's turn rule (r2bc.turns.TURN_RULES): who is demonstrated next (r2bc.turns.schedule_of)."""
    seats: Optional[list] = None
    """Several teachers (r2bc.turns.TeacherSchedule): one demonstrator per seat, each driving its own agent in
    the same episode; None: one teacher, ``demonstrator``."""

    def __post_init__(self):
        if self.expert is None:
            self.expert = self.demonstrator
        self.schedule = Schedule(self.task.n_agents, self.k)

    def new_team(self, kind: str) -> Team:
        return Team.for_task(self.task, kind, self.seeds, self.hidden)

    def start(self) -> MethodState:
        """The initial state of every method: no demonstrations yet."""
        S, T, N, A = len(self.seeds), self.task.horizon, self.task.n_agents, self.task.action_dim
        return MethodState(Buffers.empty(S, T, N, observation_size(self.task), A))

    def train_seeds(self, episodes: range) -> torch.Tensor:
        """Initial-state seeds [S, len(episodes)] of the given demonstration episodes of every training seed."""
        return torch.tensor([[episode_seed(TRAIN_NAMESPACE, s, e) for e in episodes] for s in self.seeds])


@dataclass(frozen=True)
class Method:
    name: str
    team_kind: str
    steps: Callable[[Context, MethodState, Team, int], Steps]
    """(ctx, state, team, target demos) -> a generator (r2bc.engine) that asks for its episodes and fits and
    returns the new state; ``team`` holds the state's policies and is updated."""
    description: str
    round_robin: bool = False
    """Moves in whole rounds of N demonstrations (one per agent), so it is evaluated after whole rounds."""
    needs_relabel: bool = False
    """Asks the demonstrator about states it did not visit (DAgger, DART): a person cannot be asked that."""

    def advance(self, ctx: Context, state: MethodState, team: Team, target: int) -> MethodState:
        """``steps`` answered one request at a time: the new state."""
        return run_alone(ctx.task, self.steps(ctx, state, team, target), ctx.device)

    def unit(self, task: Task) -> int:
        """Demonstrations between two points this method can stop at."""
        return task.n_agents if self.round_robin else 1

    def reachable(self, task: Task, point: int) -> int:
        """The last number of demonstrations at or below ``point`` that this method can stop at."""
        return point - point % self.unit(task)

    def check_demonstrator(self, demonstrator: Demonstrator) -> None:
        if self.needs_relabel and not demonstrator.can_relabel:
            raise ValueError(f"{self.name} needs a demonstrator that can label any state (can_relabel); "
                             f"{demonstrator.name} cannot")


def refit(ctx: Context, state: MethodState, team: Team) -> Steps:
    """Every policy of ``team`` fit on the state's buffers (warm start; the fit index is the refits so far)."""
    yield Fit(team, state.buffer, ctx.fit_settings, state.fits)
    return replace(state, fits=state.fits + 1)


def _round_robin(ctx: Context, episodes: range) -> torch.Tensor:
    """[S, M, N]: who the demonstrator drives in each of these demonstration episodes (Schedule.drives)."""
    N = ctx.task.n_agents
    drives = torch.zeros(len(episodes), N, dtype=torch.bool)
    for m, e in enumerate(episodes):
        drives[m, list(ctx.schedule.drives(e))] = True
    return drives.expand(len(ctx.seeds), len(episodes), N)


def advance_r2bc(ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
    """Algorithm 1 (``Schedule``): round c demonstrates agents 0..N-1 in turn, one episode each, while the other
    agents act with their current policies; after round c every policy is refit if c mod k == 0.

    The rounds up to the next refit (or to ``target``) use fixed policies, so their episodes are independent
    and run as one VMAS batch, for all training seeds at once: episode m of the batch is round
    ``round + m // N`` demonstrating agent ``m % N``.
    """
    N = ctx.task.n_agents
    c = ctx.schedule.batch_end(state.round, target)
    episodes = range(state.round * N, c * N)
    # act_each: bitwise the actions of a live session, which runs one episode at a time (Team.act_each)
    roles = Roles(ctx.demonstrator, drives=_round_robin(ctx, episodes), others=team.act_each)
    batch = yield Collect(ctx.train_seeds(episodes), roles)
    state = replace(state, round=c, demos=c * N, buffer=state.buffer.add(batch))
    return (yield from refit(ctx, state, team)) if ctx.schedule.refit_after(c - 1) else state


def _joint_demos(ctx: Context, n_episodes: int) -> Steps:
    """The demonstrator's joint demonstrations, episodes 0..n_episodes-1 of every seed (collected once per run:
    in lockstep, JBC and decentralized JBC ask together and the first answer is kept for both)."""
    while ctx.cache.get("joint_demos_asked") == n_episodes:  # the other method asked for them: wait a round
        yield None
    cached = ctx.cache.get("joint_demos")
    if cached is None or cached.n_episodes < n_episodes:
        ctx.cache["joint_demos_asked"] = n_episodes
        batch = yield Collect(ctx.train_seeds(range(n_episodes)), Roles(ctx.demonstrator))
        cached = ctx.cache["joint_demos"] = ctx.start().buffer.add(batch)
        del ctx.cache["joint_demos_asked"]
    return cached.first(n_episodes)


def _advance_joint_bc(ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
    """Joint BC (and its decentralized variant): the expert drives every agent and every label is kept; the
    policies are fit on the first ``target`` joint demonstrations, warm-started from the previous fit."""
    buffer = (yield from _joint_demos(ctx, ctx.budget)).first(target)
    return (yield from refit(ctx, replace(state, demos=target, round=target, buffer=buffer), team))


def _round_episodes(ctx: Context, state: MethodState, target: int) -> tuple[range, int]:
    """The episodes of the rounds from ``state.round`` up to ``target`` demonstrations, and the new round."""
    N = ctx.task.n_agents
    rounds = (target - state.demos) // N
    if rounds < 1 or target % N:
        raise ValueError(f"target {target} is not a whole number of rounds past {state.demos} (N = {N})")
    return range(state.round * N, (state.round + rounds) * N), state.round + rounds


def _joint_round(ctx: Context, state: MethodState, target: int) -> range:
    """DAgger's and DART's next round: N joint episodes (the episodes of an R2BC round), fewer if ``target``
    is nearer."""
    return range(state.demos, min(target, state.demos + ctx.task.n_agents))


def _offline(others: str):
    def advance(ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
        """Offline R2BC: round-robin demonstrations while the other agents stand still (no-op) or act uniformly
        at random; no policy is updated while collecting, so every round up to ``target`` is one batch and the
        policies are fit once on all of it (warm-started from the previous evaluation point's fit)."""
        episodes, c = _round_episodes(ctx, state, target)
        streams = seed_streams(11, ctx.seeds, state.round)
        other = zero_actor(ctx.task) if others == "noop" else random_actor(ctx.task, streams)
        roles = Roles(ctx.demonstrator, drives=_round_robin(ctx, episodes), others=other)
        batch = yield Collect(ctx.train_seeds(episodes), roles)
        state = replace(state, round=c, demos=c * ctx.task.n_agents, buffer=state.buffer.add(batch))
        return (yield from refit(ctx, state, team))

    return advance


def _advance_dagger(ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
    """DAgger with the joint oracle (Ross et al., 2011). A round is N joint episodes (the episodes of an R2BC
    round). In round r each step is driven by the demonstrator with probability beta_r = DAGGER_BETA**r and by
    the learned joint policy otherwise (the whole team at once); the demonstrator relabels every visited state
    for every agent; the data are aggregated across rounds and the policy refit after every round."""
    episodes = _joint_round(ctx, state, target)
    S, M, T, N = len(ctx.seeds), len(episodes), ctx.task.horizon, ctx.task.n_agents
    beta = DAGGER_BETA ** state.round
    streams = seed_streams(13, ctx.seeds, state.round)
    demonstrator_drives = per_seed(streams, lambda g: torch.rand(M, T, generator=g) < beta)  # [S, M, T]
    roles = Roles(ctx.demonstrator, drives=demonstrator_drives[..., None].expand(S, M, T, N), others=team.act,
                  relabel=True)
    batch = yield Collect(ctx.train_seeds(episodes), roles)
    state = replace(state, round=state.round + 1, demos=episodes.stop, buffer=state.buffer.add(batch))
    return (yield from refit(ctx, state, team))


def _advance_dart(ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
    """DART with the joint oracle (Laskey et al., 2017). A round is N joint episodes. The demonstrator drives
    every agent with Gaussian noise N(0, diag(sigma2_s)) added to its actions; the stored labels are its clean
    actions. After each refit, each training seed's sigma2_s is re-estimated as its refitted learner's squared
    error against the demonstrator on the states of the round just collected (per action dimension); round 0
    is noise-free."""
    episodes = _joint_round(ctx, state, target)
    S, M, T, N, A = len(ctx.seeds), len(episodes), ctx.task.horizon, ctx.task.n_agents, ctx.task.action_dim
    sigma2 = state.dart_sigma2 if state.dart_sigma2 is not None else torch.zeros(S, A)
    sigma = sigma2.sqrt()  # [S, A]
    streams = seed_streams(17, ctx.seeds, state.round)
    noise = per_seed(streams, lambda g: torch.randn(M, T, N, A, generator=g)) * sigma[:, None, None, None, :]
    batch = yield Collect(ctx.train_seeds(episodes), Roles(ctx.demonstrator, perturb=noise, relabel=True))
    state = replace(state, round=state.round + 1, demos=episodes.stop, buffer=state.buffer.add(batch))
    state = yield from refit(ctx, state, team)
    visited = batch.keep[..., None].float()  # [S, M, T, N, 1]
    error = team.act(batch.obs.flatten(1, 2)).view_as(batch.label) - batch.label
    sigma2 = ((error**2) * visited).sum((1, 2, 3)) / visited.sum((1, 2, 3)).clamp(min=1)
    return replace(state, dart_sigma2=sigma2)


DAGGER_BETA = 0.5
"""DAgger's mixing decays as beta_r = 0.5 ** r: round 0 is pure expert, as in Ross et al.'s experiments."""

METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method("r2bc", DECENTRALIZED, advance_r2bc,
               "Round-Robin BC: one agent demonstrated per episode, the others act with their current policies",
               round_robin=True),
        Method("jbc", JOINT, _advance_joint_bc,
               "Joint BC: one centralized network on joint expert demonstrations"),
        Method("dec_jbc", DECENTRALIZED, _advance_joint_bc,
               "Decentralized JBC: the same joint demonstrations, one network per agent"),
        Method("dagger", JOINT, _advance_dagger,
               "DAgger, joint oracle: beta-mixed learner drives, expert relabels every visited state",
               needs_relabel=True),
        Method("dart", JOINT, _advance_dart,
               "DART, joint oracle: expert drives with noise fit to the learner's error, clean labels",
               needs_relabel=True),
        # the same oracle corrections into N independent networks: with dagger and dart, which architecture
        # carries a difference to R2BC (on transport every joint network fails) is measured, not assumed
        Method("dec_dagger", DECENTRALIZED, _advance_dagger,
               "Decentralized DAgger, joint oracle: DAgger's rounds and relabels, one network per agent",
               needs_relabel=True),
        Method("dec_dart", DECENTRALIZED, _advance_dart,
               "Decentralized DART, joint oracle: DART's noise and clean labels, one network per agent",
               needs_relabel=True),
        Method("offline_noop", DECENTRALIZED, _offline("noop"),
               "Offline R2BC: round-robin demonstrations, the other agents stand still, one fit", round_robin=True),
        Method("offline_random", DECENTRALIZED, _offline("random"),
               "Offline R2BC: round-robin demonstrations, the other agents act at random, one fit", round_robin=True),
        Method("central_r2bc", JOINT, advance_r2bc,
               "Centralized R2BC: one joint network acts for the others, loss masked to the demonstrated agent",
               round_robin=True),
    ]
}


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(METHODS)}")
    return METHODS[name]
