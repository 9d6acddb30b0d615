"""Who to teach next: a turn rule gives each demonstration to an agent, and K teachers drive K agents at once.

Algorithm 1 gives the person's next demonstration to the next agent in a fixed order (round-robin,
``r2bc.methods.Schedule``). A person's minutes are what is scarce, and a fixed order spends them on agents that
already do well. A turn rule that follows need instead:

    round-robin   agent e mod N (Algorithm 1; ``advance_by_need`` runs r2bc's own round-robin step for it)
    uncertainty   the agent whose bootstrap ensemble disagrees most on the states the team visited in its
                  latest episodes; it needs no expert, so a person can use it
    weakest       the agent whose actions lie furthest from a relabelling demonstrator's on those states
                  (analysis only: a person cannot label states they did not see) — what a perfect estimate of
                  need would choose

Both adaptive rules keep Algorithm 1's cadence, so that only *who* is taught differs: the first round is
round-robin (a need needs a fit), every policy is refit after every k rounds' worth of demonstrations (k·N),
and between two refits the demonstrations go one episode at a time, each to the agent in most need, measured
again after every episode on the latest N episodes' states (ties: the next agent in round-robin order after
the last one taught). The policies that act are fit exactly as R2BC's; the ensemble only measures need.

The ensemble: ``ENSEMBLE_MEMBERS`` networks per agent and training seed, each initialised on its own and fit
(warm-started, like the policies) on its own share of that agent's demonstrated steps (``bootstrap``), drawn
from a counter-based hash of (seed, member, episode, step, agent, refit), so a seed's draws do not depend on
the seeds beside it. Disagreement: the
variance across members of the agent's action in the networks' unit box, averaged over action elements and
visited steps.

Several teachers (``seat_drives``): K demonstrators each drive a different agent in the same episode while the
others act; every agent still gets its demonstrations in turn, so a round is ⌈N/K⌉ episodes — episode m of a
round gives seat j agent m·K + j (the last episode of a round leaves a seat idle when K does not divide N).
``Teachers`` routes each seat's demonstrator to its agent.
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from r2bc.buffer import Buffers
from r2bc.collect import Roles
from r2bc.demonstrators import Demonstrator
from r2bc.engine import Collect, Fit, Steps
from r2bc.methods import ROUND_ROBIN, Context, MethodState, advance_r2bc, refit
from r2bc.policies import DECENTRALIZED, Team
from r2bc.randomness import hash_uniform

TURN_RULES = (ROUND_ROBIN, "uncertainty", "weakest")
ENSEMBLE_MEMBERS = 3
"""Bootstrap networks per agent: enough to rank agents by disagreement, cheap beside the policies' own fit."""
_BOOTSTRAP_SALT = 0xB0075


def check_rule(rule: str) -> str:
    if rule not in TURN_RULES:
        raise ValueError(f"unknown turn rule {rule!r}; expected one of {', '.join(TURN_RULES)}")
    return rule


# -- need ---------------------------------------------------------------------------------------------------


def ensemble_for(ctx: Context, members: int = ENSEMBLE_MEMBERS) -> Team:
    """Every training seed's bootstrap networks: a decentralized team of S·members "seeds" (member m of seed s
    at index s·members + m), initialised apart from the policies (its own seed ids)."""
    ids = [1_000_003 * (m + 1) + s for s in ctx.seeds for m in range(members)]
    return Team.for_task(ctx.task, DECENTRALIZED, ids, ctx.hidden)


def bootstrap(buffer: Buffers, seeds: list[int], members: int, draw: int) -> Buffers:
    """[S·members, E, T, N, ...]: each member's share of the demonstrations — every demonstrated step of every
    agent kept with probability 1 - 1/e, the share of distinct rows a bootstrap sample holds (its duplicates
    dropped: the fit takes no weights). Steps, not whole episodes, so that members differ from the first
    demonstration on; ``draw`` (the refit's index) makes every refit draw afresh."""
    S, E, T, N, _ = buffer.obs.shape
    key = lambda k, size: torch.arange(size).view(*([1] * k), size, *([1] * (4 - k)))
    u = hash_uniform(_BOOTSTRAP_SALT, torch.tensor(seeds).view(S, 1, 1, 1, 1), key(1, members), draw,
                     key(2, E), key(3, T), key(4, N))  # [S, members, E, T, N]
    keep = buffer.keep[:, None] & (u < 1 - math.exp(-1))
    repeat = lambda x: x.repeat_interleave(members, dim=0)
    return Buffers(repeat(buffer.obs), repeat(buffer.label), keep.reshape(S * members, E, T, N))


def _mean_over_visited(per_step: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """[S, W, T, N] -> [S, N]: the mean over the steps that happened."""
    weight = alive[..., None].float()
    return (per_step * weight).sum((1, 2)) / weight.sum((1, 2)).clamp(min=1)


def disagreement(ensemble: Team, members: int, obs: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """[S, N]: each agent's ensemble variance (unit box, mean over action elements) on obs [S, W, T, N, O]."""
    S, W, T, N, O = obs.shape
    seen = obs.reshape(S, W * T, N, O).repeat_interleave(members, dim=0)
    unit = ensemble.to_unit(ensemble.act(seen)).view(S, members, W, T, N, -1)
    return _mean_over_visited(unit.var(1, unbiased=False).mean(-1), alive)


def imitation_error(team: Team, relabeler: Demonstrator, obs: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """[S, N]: each agent's squared distance (unit box) from the relabelling demonstrator on obs [S, W, T, N, O]."""
    S, W, T, N, O = obs.shape
    seen = obs.reshape(S, W * T, N, O)
    mine = team.to_unit(team.act(seen))
    theirs = team.to_unit(relabeler.act(seen, torch.ones(S, W * T, N, dtype=torch.bool)))
    return _mean_over_visited(((mine - theirs) ** 2).mean(-1).view(S, W, T, N), alive)


def most_in_need(need: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
    """[S]: the agent of largest need per seed; among equal needs, the first in round-robin order after
    ``last`` [S] (the agent taught last)."""
    N = need.shape[1]
    after = (torch.arange(N)[None, :] - last[:, None] - 1) % N  # 0 for the agent right after the last one
    tied = need == need.max(1, keepdim=True).values
    return torch.where(tied, after, N).argmin(1)


# -- the schedule -------------------------------------------------------------------------------------------


class NeedSchedule:
    """R2BC with a turn rule: ``steps`` advances like a method's step (r2bc.methods.Method.steps). What the rule
    keeps between calls — the ensemble's weights, its refits, each choice's needs (``log``) — lives in the
    state (``MethodState.turns``), so a run checkpoints and resumes it with the rest."""

    def __init__(self, ctx: Context, rule: str, members: int = ENSEMBLE_MEMBERS):
        self.ctx, self.rule, self.members = ctx, check_rule(rule), members

    def steps(self, ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
        N = ctx.task.n_agents
        memory = state.turns or {"ensemble_fits": 0, "log": []}
        memory = {**memory, "log": list(memory["log"])}
        ensemble = self._ensemble(memory)
        if self.rule == ROUND_ROBIN or state.round == 0:  # Algorithm 1 itself; a need needs a first fit
            state = yield from advance_r2bc(ctx, state, team, target)
            if ensemble is not None and state.fits > memory["ensemble_fits"]:
                yield from self._refit_ensemble(ensemble, memory, state)
            return self._keep(state, ensemble, memory)
        per_refit = ctx.k * N
        while state.demos < target:
            need = self.need(team, ensemble, state.buffer)
            last = self._last_taught(state.buffer)
            agent = most_in_need(need, last)
            memory["log"].append({"demo": state.demos, "agent": agent.tolist(), "need": need.tolist()})
            drives = torch.zeros(len(ctx.seeds), 1, N, dtype=torch.bool)
            drives[torch.arange(len(ctx.seeds)), 0, agent] = True
            roles = Roles(ctx.demonstrator, drives=drives, others=team.act_each)
            batch = yield Collect(ctx.train_seeds(range(state.demos, state.demos + 1)), roles)
            state = replace(state, demos=state.demos + 1, buffer=state.buffer.add(batch))
            if state.demos % per_refit == 0:  # k rounds' worth: every policy is refit, as Algorithm 1 does
                state = yield from refit(ctx, replace(state, round=state.demos // N), team)
                if ensemble is not None:
                    yield from self._refit_ensemble(ensemble, memory, state)
        return self._keep(replace(state, round=state.demos // N), ensemble, memory)

    def need(self, team: Team, ensemble: Team | None, buffer: Buffers) -> torch.Tensor:
        """[S, N]: every agent's need on the states of the latest N demonstration episodes."""
        latest = self._latest(buffer)
        if self.rule == "uncertainty":
            return disagreement(ensemble, self.members, *latest)
        return imitation_error(team, self.ctx.expert, *latest)

    def _ensemble(self, memory: dict) -> Team | None:
        if self.rule != "uncertainty":
            return None
        ensemble = ensemble_for(self.ctx, self.members)
        if "ensemble" in memory:
            ensemble.load_state_dict(memory["ensemble"])
        return ensemble

    @staticmethod
    def _keep(state: MethodState, ensemble: Team | None, memory: dict) -> MethodState:
        return replace(state, turns={**memory, **({"ensemble": ensemble.state_dict()} if ensemble else {})})

    def _latest(self, buffer: Buffers) -> tuple[torch.Tensor, torch.Tensor]:
        """The latest N episodes' observations [S, W, T, N, O] and which steps happened [S, W, T]."""
        recent = slice(max(0, buffer.n_episodes - self.ctx.task.n_agents), buffer.n_episodes)
        # an R2BC episode keeps its demonstrated agent's label exactly while the episode is alive
        return buffer.obs[:, recent], buffer.keep[:, recent].any(-1)

    @staticmethod
    def _last_taught(buffer: Buffers) -> torch.Tensor:
        """[S]: the agent demonstrated in each seed's latest episode."""
        return buffer.keep[:, -1].any(1).float().argmax(-1)

    def _refit_ensemble(self, ensemble: Team, memory: dict, state: MethodState) -> Steps:
        fits = memory["ensemble_fits"]
        yield Fit(ensemble, bootstrap(state.buffer, self.ctx.seeds, self.members, fits), self.ctx.fit_settings, fits)
        memory["ensemble_fits"] = fits + 1


def schedule_of(ctx: Context):
    """The schedule R2BC follows under ``ctx``'s turn rule or teachers (r2bc.methods.Context)."""
    if ctx.seats is not None:
        if ctx.turns != ROUND_ROBIN:
            raise ValueError("several teachers take their turns round-robin (--teachers with --turns "
                             f"{ctx.turns} is not a schedule r2bc has)")
        return TeacherSchedule(ctx.seats)
    return NeedSchedule(ctx, ctx.turns)


# -- several teachers ---------------------------------------------------------------------------------------


SEAT_DELAYS = (1.0, 0.8, 1.2)
"""Seat j's reaction delay is the configured one times SEAT_DELAYS[j mod 3]: people differ (0.25 s: 0.25, 0.2,
0.3 s)."""


def seat_demonstrators(spec, task, expert, teachers: int) -> list[Demonstrator]:
    """K simulated teachers from one demonstrator spec (r2bc.demonstrators.DemonstratorSpec): seat j sees with
    its own reaction delay (``SEAT_DELAYS``) and draws its stick noise from its own seed (the spec's + j)."""
    out = []
    for j in range(teachers):
        mine = spec.imperfections
        mine = replace(mine, seed=mine.seed + j, reaction_delay=mine.reaction_delay * SEAT_DELAYS[j % len(SEAT_DELAYS)])
        out.append(replace(spec, imperfections=mine).build(task, expert))
    return out


def episodes_per_round(n_agents: int, teachers: int) -> int:
    return math.ceil(n_agents / teachers)


def seat_drives(n_agents: int, teachers: int, episode: int) -> list[int]:
    """The agent each seat drives in demonstration ``episode`` (-1: that seat sits this episode out)."""
    if not 1 <= teachers <= n_agents:
        raise ValueError(f"teachers must be between 1 and the number of agents ({n_agents}), got {teachers}")
    first = (episode % episodes_per_round(n_agents, teachers)) * teachers
    return [first + j if first + j < n_agents else -1 for j in range(teachers)]


class Teachers(Demonstrator):
    """K demonstrators, one per seat, each answering for the agent its seat drives (``seat_of`` [S, M, N]: the
    seat driving each agent, -1 for none). Each is asked about every step of every episode, as a person watches
    the screen whether or not their robot moves, so a simulated person's reaction history stays its own."""

    can_relabel = False

    def __init__(self, seats: list[Demonstrator], seat_of: torch.Tensor):
        self.seats, self.seat_of = seats, seat_of
        self.name = f"{len(seats)} teachers"

    def start(self, keys: torch.Tensor) -> None:
        for seat in self.seats:
            seat.start(keys)

    def act(self, obs: torch.Tensor, drives: torch.Tensor) -> torch.Tensor:
        answers = []
        for j, seat in enumerate(self.seats):
            mine = drives & (self.seat_of == j)
            answers.append(torch.where(mine[..., None], seat.act(obs, mine), 0.0))
        return torch.stack(answers).sum(0)

    def describe(self) -> dict:
        return {**super().describe(), "seats": [seat.describe() for seat in self.seats]}


class TeacherSchedule:
    """R2BC with K teachers (``seats``, one demonstrator each): a round is ⌈N/K⌉ episodes in which every agent
    is demonstrated once (``seat_drives``), the agents no seat drives act with their current policies, and
    every policy is refit after every k-th round, as Algorithm 1 does. With one seat it is R2BC, episode for
    episode. ``steps`` advances like a method's step; demonstrations are counted per agent (N per round)."""

    def __init__(self, seats: list[Demonstrator]):
        self.seats = seats

    def steps(self, ctx: Context, state: MethodState, team: Team, target: int) -> Steps:
        S, N, K = len(ctx.seeds), ctx.task.n_agents, len(self.seats)
        per_round = episodes_per_round(N, K)
        c = ctx.schedule.batch_end(state.round, target)  # rounds of N demonstrations, as R2BC's
        episodes = range(state.round * per_round, c * per_round)
        seat_of = torch.full((len(episodes), N), -1)
        for m, e in enumerate(episodes):
            for seat, agent in enumerate(seat_drives(N, K, e)):
                if agent >= 0:
                    seat_of[m, agent] = seat
        seat_of = seat_of.expand(S, len(episodes), N)
        roles = Roles(Teachers(self.seats, seat_of), drives=seat_of >= 0, others=team.act_each)
        batch = yield Collect(ctx.train_seeds(episodes), roles)
        state = replace(state, round=c, demos=c * N, buffer=state.buffer.add(batch))
        return (yield from refit(ctx, state, team)) if ctx.schedule.refit_after(c - 1) else state
