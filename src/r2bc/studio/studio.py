"""The studio's loop: cards, countdowns, deadline ticks, pauses and discards around a Session.

Everything here runs on one asyncio event loop. A tick applies the person's latest input, steps the episode
(r2bc.studio.live), records it and sends the state to every page; ticks follow a deadline schedule (``t_next +=
period``): the mean rate is exact, a late tick does not shift the ones after it. Fits and evaluations run in
worker processes (r2bc.studio.background); their results are swapped in between episodes.

Phases: ready (a card: who you control; press A) -> countdown -> waiting for the refit (only if it has not
finished) -> running -> ready for the next episode. Pause (Start / Esc, a hidden tab, a closed page, or input
older than the deadman time) stops the clock; A resumes after a countdown. B discards the episode in flight and
replays the same agent from the same initial state. Watch and intervene, replay: r2bc.studio.views.

What the person did, as they did it: an episode's attempt number is given out when its countdown starts, so a
stick held through the 3-2-1 is the first tick's input (never zeros the person did not make); each input names
the tick the page showed (the next episode's start, during a countdown), and each step records how many ticks
old that was, by which the stored labels are aligned to what the person saw (r2bc.storage.episodes). The
deadman pauses on silence, not on delay: any input of the driving page counts, late or not."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Optional

import torch

from r2bc.demonstrators import Person
from r2bc.session import Plan, Session
from r2bc.studio.background import BackgroundJobs
from r2bc.studio.controls import Controls
from r2bc.studio.live import DEMONSTRATOR, INTERVENTION, LiveEpisode
from r2bc.studio.stalls import StallTrace
from r2bc.studio.messages import StudioMessages
from r2bc.studio.timing import Clock, StudioOptions, freeze_collector, hold_collections, link_latency, tick_timing
from r2bc.studio.views import Watch, replay
from r2bc.tasks import make_env
from r2bc.web import protocol
from r2bc.web.pages import Pages, cancel
from r2bc.web.world import Preview

log = logging.getLogger("r2bc.studio")
HIDDEN = "the page was hidden (another tab or window in front of it)"


class Studio(StudioMessages, Pages):
    def __init__(self, session: Session, options: StudioOptions = StudioOptions(), refits=None, evaluations=None,
                 clock: Clock | None = None):
        super().__init__(seats=session.config.teachers)
        self.session, self.options = session, options
        self.task = session.task
        self.clock = clock or Clock()
        self.stalls = StallTrace.from_environment()  # R2BC_STALL_TRACE: what a late tick waited on
        self.jobs = BackgroundJobs(session, refits, evaluations)
        self.controls = Controls(session.folder)
        self.watch = Watch(session.config.budget, self.task.dt)
        self.person = Person(self.task.n_agents, self.task.action_dim)
        self.awaits_answers = session.config.demonstrator.kind != "person"
        """A simulated demonstrator drives: every tick waits for its answer to the state it follows."""
        self.view, self.phase = "teach", "ready"
        self.plan: Plan = session.next_plan()
        self.episode: Optional[LiveEpisode] = None
        self.env = make_env(self.task, 1)
        self.preview = Preview(self.task)
        self.attempt = 0
        """Counts episode starts; inputs name the attempt they answer, so a late one is not applied."""
        K = session.config.teachers
        self.last_input_at = [-math.inf] * K
        """Per seat: when its page last sent input (its deadman)."""
        self.last_input_tick = [-1] * K
        """Per seat: the newest tick the applied input's maker had seen (-1: no input this episode yet)."""
        self.ready: set[int] = set()
        """The seats that pressed A for the episode to come (with several teachers it starts when all have)."""
        self.rtts: list[float] = []
        """ms: the link's round trips the page reported during this episode"""
        self.applied_seq = self.last_seq = -1
        self.last_sent = 0.0
        self.pause_reason: Optional[str] = None
        self._discard = False
        self._wake = asyncio.Event()
        self._input_event = asyncio.Event()
        self.done = asyncio.Event()
        self._main: Optional[asyncio.Task] = None

    demonstrator_name = "person"
    """Recorded with each episode: who demonstrated (the teach command names a simulated person)."""

    # ---- lifecycle --------------------------------------------------------------------------------------
    async def start(self) -> None:
        await self.jobs.start()
        freeze_collector()
        self._main = asyncio.create_task(self._run())

    async def finished(self) -> None:
        """Until the session is done (``options.stop_after``); raises what ended the loop if it failed."""
        done = asyncio.ensure_future(self.done.wait())
        try:
            await asyncio.wait({done, self._main}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            done.cancel()
        if self._main.done() and not self._main.cancelled() and self._main.exception() is not None:
            raise self._main.exception()

    async def close(self) -> None:
        await cancel(self._main)
        self.jobs.close()
        self.stalls.close()

    # ---- clients ----------------------------------------------------------------------------------------
    def greeting(self) -> list[dict]:
        return [self.hello(), self.card()] + ([self._episode_start_message()] if self.episode is not None else [])

    def on_driver(self, client: int, why: str) -> None:
        self.session.note("driver", page=client, why=why, seat=self.seat_of(client))
        if len(self.drivers) > 1:  # every page's card says which robot is whose
            asyncio.ensure_future(self.broadcast(self.card()))
        if why == "took control":  # another person at another page: they get a countdown, not a moving robot
            self._pause("another page took control: press A there to go on")

    def unwatched(self, why: str) -> None:
        if why == "closed" and self.phase == "paused" and self.pause_reason == HIDDEN:
            self.pause_reason = "the page was closed"  # a closing tab hides first; a reopened one reads this
            asyncio.ensure_future(self.broadcast(self.card()))
            return
        self._pause(HIDDEN if why == "hidden" else "the page was closed")

    # ---- messages ---------------------------------------------------------------------------------------
    async def handle(self, client: int, msg: protocol.AnyMessage) -> None:
        kind, seat = msg.type, self.seat_of(client) or 0
        if kind == "input":
            self._on_input(msg, seat)
        elif kind == "start":
            if self.view == "replay":
                await self.refuse(client, "Replay shows recorded episodes: switch to Teach (or Watch) to start one")
            elif self.phase in ("ready", "paused"):
                self.ready.add(seat)
                if self.ready >= set(self._active_seats()):  # every seat that drives this episode is ready
                    self._wake.set()
                else:
                    await self.broadcast(self.card())
        elif kind == "discard":
            if self.phase in ("running", "paused", "countdown") and self.episode is not None:
                self._discard = True
                self._wake.set()
                self._input_event.set()
            elif self.phase == "countdown":  # before the episode: B cancels the countdown
                self.phase = "ready"
        elif kind == "pause":
            self._pause("paused (Start / Esc)")
        elif kind == "visibility":
            self.visibility(client, msg.hidden)
        elif kind == "select":
            self.watch.selected = msg.robot
        elif kind == "view":
            await self._set_view(client, msg.view)
        elif kind == "replay":
            await self._send(client, replay(self.session, msg.kind, msg.index))
        elif kind == "mapping":
            await self.broadcast({"type": "controls", "controls": self.controls.remap(msg.mapping)})

    def _on_input(self, msg: protocol.Input, seat: int = 0) -> None:
        if seat not in self._active_seats():
            return  # a seat that sits this episode out (or watch mode's other seats): its sticks drive nothing
        self.last_input_at[seat] = self.clock.now()  # the controller is there, however late this input is
        if msg.attempt is not None and msg.attempt != self.attempt:
            return  # an answer to an earlier episode's state, arriving late
        self.last_seq, self.last_sent = msg.seq, msg.sent
        if self.episode is None:
            seen = 0  # before the episode the page shows its start
        else:  # a client that does not say which state it saw is taken to have seen the newest
            seen = self.episode.t if msg.tick is None else msg.tick
        self.last_input_tick[seat] = max(self.last_input_tick[seat], seen)
        if msg.rtt is not None and self.episode is not None:
            self.rtts.append(msg.rtt)
        if self.plan.kind == "watch":
            robot = self.watch.on_input(msg.hold, msg.robot)
            if msg.actions:
                self.person.set_input(robot, self.task.from_unit(torch.tensor(msg.actions[0]), robot))
        else:  # sticks arrive in the unit box; the robots take the task's units
            for agent, action in zip(self.plan.drives if not self.plan.seats else [self.plan.seats[seat]], msg.actions):
                self.person.set_input(agent, self.task.from_unit(torch.tensor(action, dtype=torch.float32), agent))
        self._input_event.set()

    def _pause(self, reason: str) -> None:
        if self.phase in ("running", "countdown"):
            self.phase = "paused"
            self.pause_reason = reason
            self.ready.clear()  # every seat presses A again to go on
            self.person.release()
            self._wake.clear()
            self._input_event.set()
            asyncio.ensure_future(self.broadcast(self.card()))

    async def _set_view(self, client: int, view: str) -> None:
        if view == self.view or view not in self.options.views:
            return  # the page offers no other view
        if self.episode is not None or self.phase != "ready":  # switch between episodes only
            await self.refuse(client, "an episode is under way: finish it, or redo it with B, then switch views")
            return
        self.view = view
        if view in ("teach", "watch"):
            self.plan = self.session.next_plan(watch=view == "watch")
        await self.broadcast(self.card())

    # ---- the main loop ----------------------------------------------------------------------------------
    async def _run(self) -> None:
        try:
            while True:
                await self._choose_robot()
                self.phase, self.pause_reason = "ready", None
                self._wake.clear()
                self.ready.clear()
                await self.broadcast(self.card())
                await self._wait_wake()
                if self._stop_reached():
                    while not self._finished():
                        await self._poll_jobs(block=True)
                    self.phase = "done"
                    await self.broadcast(self.card())
                    self.done.set()
                    return
                self._new_attempt()
                if not await self._countdown():
                    continue
                if self.options.wait_for_refit and self.session.version < self.plan.policy_version:
                    self.phase = "waiting for refit"
                    await self.broadcast(self.card())
                    while self.session.version < self.plan.policy_version:
                        await self._poll_jobs(block=True)
                await self._run_episode(self.plan)
                self.plan = self.session.next_plan(watch=self.view == "watch")
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("the studio loop failed")
            await self.broadcast({"type": "error", "message": "the studio loop failed; see the server log"})
            raise

    async def _choose_robot(self) -> None:
        """The uncertainty rule names the next robot once the refit it is due is in (r2bc.needs): wait for it."""
        if self.plan.kind != "demonstration" or self.plan.drives or self.plan.seats:
            return
        self.phase = "waiting for refit"
        await self.broadcast(self.card())
        self.jobs.maybe_refit()
        while not self.plan.drives:
            await self._poll_jobs(block=True)
            self.plan = self.session.next_plan()
            await asyncio.sleep(0.05)  # a refit that is not submitted yet is waited for, not spun on

    def _stop_reached(self) -> bool:
        stop = self.options.stop_after
        return stop is not None and self.session.demos >= stop

    def _finished(self) -> bool:
        """The session has its demonstrations, and their refit and score are in."""
        return (self._stop_reached() and self.jobs.idle and self.session.version >= self.session.refits_due
                and not self.session.unscored_versions())

    async def _poll_jobs(self, block: bool = False) -> None:
        await self.jobs.poll(self.episode is None, self.broadcast, self._progress, block=block)

    async def _wait_wake(self) -> None:
        """Until the person presses A (``_wake`` is cleared by the caller before it shows the card), taking in
        finished jobs meanwhile; returns early once a stopping session is finished."""
        while not self._wake.is_set():
            try:
                await asyncio.wait_for(self._wake.wait(), timeout=0.05)
            except asyncio.TimeoutError:
                pass
            await self._poll_jobs()
            if self._stop_reached():
                return

    def _new_attempt(self) -> None:
        """The next episode's number, given out as its countdown starts: the page tags its input with it, so a
        stick held through the countdown drives the first tick."""
        self.attempt += 1
        self.last_input_tick = [-1] * len(self.last_input_tick)
        self.person.release()

    async def _countdown(self) -> bool:
        """3-2-1; False if a discard or pause came in meanwhile."""
        self.phase = "countdown"
        end = self.clock.now() + self.options.countdown
        while True:
            left = end - self.clock.now()
            await self.broadcast({**self.card(), "countdown": max(0.0, round(left, 1))})
            if left <= 0:
                break
            await self.clock.sleep_until(self.clock.now() + min(left, 1.0 if left > 1 else left))
            await self._poll_jobs()
            if self.phase != "countdown":
                return False
        return True

    # ---- one episode ------------------------------------------------------------------------------------
    async def _run_episode(self, plan: Plan) -> None:
        s, opts = self.session, self.options
        ep = LiveEpisode(self.task, plan.seed, self.person, s.team, env=self.env)
        self.episode, self._discard = ep, False
        self.rtts = []
        delays: list[int] = []
        self.watch.start_episode()
        started, self.phase = time.time(), "running"
        hold_collections(True)
        await self.broadcast(self._episode_start_message())
        await self.broadcast(self.card())
        lockstep, period = opts.speed <= 0, self.task.dt / opts.speed if opts.speed > 0 else 0.0
        # the first tick comes one period after the initial state is shown, as every later tick does after the
        # state it answers: a person (or a simulated one) has that period to respond
        t_next = self.clock.now() + period
        self.last_input_at = [self.clock.now()] * len(self.last_input_at)
        late, step_seconds = [], []
        try:
            while not ep.finished and not self._discard:
                if self.phase == "paused":
                    await self._wait_wake()
                    if self._discard:
                        break
                    if not await self._countdown():
                        continue
                    self.phase = "running"
                    await self.broadcast(self.card())
                    t_next = self.clock.now()
                    self.last_input_at = [self.clock.now()] * len(self.last_input_at)  # the deadman counts from here
                if not lockstep:
                    await self.clock.sleep_until(t_next)
                # a simulated demonstrator's answer to this tick's state is waited for, at any speed: it never
                # races the clock (the tick is late then, and counted), so its demonstrations are the same at
                # any speed and any load; a person's input is applied as it is when the tick comes
                if (lockstep or (self.awaits_answers and plan.drives)) and not await self._await_input(ep.t):
                    continue
                if not lockstep:
                    late.append(self.clock.now() - t_next)
                    self.stalls.tick(ep.t, t_next, self.clock.now())
                if self.phase != "running" or self._discard:
                    continue
                taken = self.watch.tick(ep.t) if plan.kind == "watch" else None
                silent = [j for j in self._active_seats() if self.clock.now() - self.last_input_at[j] > opts.deadman]
                if (plan.drives or taken is not None) and not (lockstep or self.awaits_answers) and silent:
                    seat = f" from seat {silent[0] + 1}" if plan.seats else ""
                    self._pause(f"no input{seat} for {opts.deadman:.1f} s (controller unplugged or page frozen?)")
                    continue
                tick_start = time.perf_counter()
                delays.append(self._tick(ep, plan, taken))
                step_seconds.append(time.perf_counter() - tick_start)
                await self.broadcast(self._state_message(ep, plan))
                await self._poll_jobs()
                t_next += period
        finally:
            self.episode = None
            hold_collections(False)
        if self._discard:
            s.discard(plan, started, ep.t, reason="discarded by the demonstrator (B)")
            await self.broadcast({"type": "episode_end", "kept": False, "reason": "the same robot and start come "
                                  "again", **self._progress()})
            return
        takeovers = self.watch.end(ep.t, "the episode ended") if plan.kind == "watch" else []
        episodes, source, policy, delay = ep.recorded()
        timing = {**tick_timing(late, step_seconds), **link_latency(delays, self.rtts)}
        record = s.record(plan, episodes, source, policy, started, takeovers, demonstrator=self.demonstrator_name,
                          timing=timing, delay=delay)
        await self.broadcast({"type": "episode_end", "kept": True, "return": record["return"],
                              "success": record["success"], "steps": record["steps"], **self._progress()})
        self.jobs.maybe_refit()
        await self._poll_jobs()

    def _tick(self, ep: LiveEpisode, plan: Plan, taken: Optional[int]) -> int:
        """One control period: the person drives the plan's agents, or the robot taken over (watch). Returns
        how many ticks old the state was that the applied input's maker saw."""
        drives = torch.zeros(self.task.n_agents, dtype=torch.bool)
        delay = torch.full((self.task.n_agents,), max(0, ep.t - max(self.last_input_tick[0], 0)))
        for seat, agent in enumerate(plan.seats):  # each seat's robot: how old the state its teacher saw was
            if agent >= 0:
                delay[agent] = max(0, ep.t - max(self.last_input_tick[seat], 0))
        if plan.kind == "watch":
            if taken is not None:
                drives[taken] = True
            keep = drives if self.session.config.keep_interventions else torch.zeros_like(drives)
            ep.tick(drives, keep, source=INTERVENTION, delay=delay)
        else:
            drives[list(plan.drives)] = True
            ep.tick(drives, source=DEMONSTRATOR, delay=delay)
        self.applied_seq = self.last_seq
        return int(delay[drives].max()) if drives.any() else 0

    async def _await_input(self, tick: int) -> bool:
        """Lockstep: wait for the answer to the state of ``tick``."""
        deadline = time.monotonic() + self.options.lockstep_timeout
        while min(self.last_input_tick[j] for j in self._active_seats()) < tick and self.phase == "running" \
                and not self._discard:
            self._input_event.clear()
            try:
                await asyncio.wait_for(self._input_event.wait(), timeout=max(0.0, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                self._pause(f"no answer for {self.options.lockstep_timeout:.0f} s")
                return False
        return self.phase == "running" and not self._discard
