"""The studio's loop: cards, countdowns, deadline ticks, refits and scores around a Session.

Everything here runs on one asyncio event loop. A tick applies the person's latest input, steps the episode
(r2bc.studio.live), records it and sends the state to every page; ticks follow a deadline schedule
(``t_next += period``), so the mean rate is exact and a late tick does not shift the ones after it. Fits and
evaluations run in worker processes (r2bc.studio.worker); their results are swapped in between episodes.

Phases: ready (a card: who you control; press A) -> countdown -> waiting for the refit (only if it has not
finished) -> running -> ready for the next episode. Pause (Start / Esc, a hidden tab, a closed page, or input
older than the deadman time) stops the clock; A resumes after a countdown. B discards the episode in flight
and replays the same agent from the same initial state.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from concurrent.futures import Future
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import torch

from r2bc.demonstrators import Person
from r2bc.studio import worker as jobs
from r2bc.studio.live import DEMONSTRATOR, INTERVENTION, LiveEpisode, agent_colour, geometry, lidar_rays, poses
from r2bc.studio.pages import Pages, Send, agents_on_page
from r2bc.studio.protocol import BadMessage
from r2bc.studio.session import JOINT, ROUND_ROBIN, Plan, Session
from r2bc.studio import storage
from r2bc.tasks import make_env

log = logging.getLogger("r2bc.studio")


DEFAULT_CONTROLS = {
    "deadzone": 0.1,
    "start": "A / Space / Enter",
    "discard": "B / Backspace",
    "pause": "Start / Esc",
    "intervene_hold": "RB / Shift (hold)",
    "select_robot": "D-pad left/right / Tab",
    "help": "H / ?",
    "lidar": "L",
    "keys": [["KeyW", "KeyA", "KeyS", "KeyD"], ["ArrowUp", "ArrowLeft", "ArrowDown", "ArrowRight"],
             ["KeyI", "KeyJ", "KeyK", "KeyL"]],
    "sticks": [[0, 0, 1], [0, 2, 3], [1, 0, 1]],
}
"""Joint mode assigns agent i key cluster keys[i] (up, left, down, right) and stick sticks[i] = [pad, x axis,
y axis]: two pads, three sticks, as in the paper's joint demonstrations. Saved with the session."""


@dataclass(frozen=True)
class StudioOptions:
    countdown: float = 3.0
    """Seconds of 3-2-1 before each episode (and after a pause)."""
    speed: float = 1.0
    """Simulated seconds per wall second: 1 real time, 0.5 slow motion for beginners. 0: lockstep, each tick
    waits for the demonstrator's answer to the previous state (a simulated person at full speed)."""
    deadman: float = 0.3
    """Input older than this (seconds) gives zero action and pauses the episode."""
    lockstep_timeout: float = 10.0
    wait_for_refit: bool = True
    """Algorithm 1: the next episode waits for the refit. False: episodes continue on the current policies
    and refits are swapped in when they arrive (an explicit option, never the default)."""
    stop_after: Optional[int] = None
    """Stop (and close the studio) once the session holds this many demonstrations and their refit and score
    are in."""


class Clock:
    """Wall time for the deadline schedule; tests replace it with a fake one."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        await asyncio.sleep(max(0.0, delay))


class Studio(Pages):
    def __init__(self, session: Session, options: StudioOptions = StudioOptions(), refits=None, evaluations=None,
                 clock: Clock | None = None):
        super().__init__()
        self.session, self.options = session, options
        self.task = session.task
        self.clock = clock or Clock()
        self.refits = refits if refits is not None else jobs.Worker()
        self.evaluations = evaluations if evaluations is not None else jobs.Worker()
        self.person = Person(self.task.n_agents, self.task.action_dim)
        self.view = "teach"
        self.phase = "ready"
        self.plan: Plan = session.next_plan()
        self.episode: Optional[LiveEpisode] = None
        self.env = make_env(self.task, 1)
        self.selected_robot = 0
        self.intervention: Optional[dict] = None
        """The takeover in progress (watch mode): robot, start step, seconds left."""
        self.interventions: list[dict] = []
        self.attempt = 0
        """Counts episode starts; inputs name the attempt they answer, so a late one is not applied."""
        self.last_input_at = -math.inf
        self.last_input_tick = -1
        self.applied_seq = -1
        self.last_seq = -1
        self.last_sent = 0.0
        self.held = False
        self.pause_reason: Optional[str] = None
        self._discard = False
        self._wake = asyncio.Event()
        self._input_event = asyncio.Event()
        self._refit_future: Optional[Future] = None
        self._pending_results: list[dict] = []
        self._score_futures: list[Future] = []
        self.reference: Optional[dict] = None
        self.done = asyncio.Event()
        self.controls = self._load_controls()
        self._main: Optional[asyncio.Task] = None

    # ---- lifecycle --------------------------------------------------------------------------------------
    async def start(self) -> None:
        ref_file = self.session.folder / "reference.json"
        if ref_file.exists():
            self.reference = json.loads(ref_file.read_text())
        else:
            fut = self.evaluations.submit(jobs.reference, {"task": self.task.name, "expert": self.session.config.expert})
            self.reference = await asyncio.wrap_future(fut)
            tmp = ref_file.with_name("reference.json.tmp")
            tmp.write_text(json.dumps(self.reference, indent=2) + "\n")
            tmp.replace(ref_file)
        self._maybe_refit()
        for v in self.session.unscored_versions():
            self._submit_score(v)
        self._main = asyncio.create_task(self._run())

    async def close(self) -> None:
        if self._main is not None:
            self._main.cancel()
            try:
                await self._main
            except (asyncio.CancelledError, Exception):
                pass
        self.refits.close()
        self.evaluations.close()

    # ---- clients ----------------------------------------------------------------------------------------
    async def connect(self, client: int, send: Send) -> None:
        self.clients[client] = send
        await send(self.hello())
        await send(self.card())
        if self.episode is not None:
            await send(self._episode_start_message())

    def unwatched(self, why: str) -> None:
        self._pause(f"the page is {why}" if why == "hidden" else "the page was closed")

    def hello(self) -> dict:
        s = self.session
        return {"type": "hello", "task": self.task.name, "mode": s.config.mode, "n_agents": self.task.n_agents,
                "controls_layout": self.task.controls, "action_units": list(self.task.action_units),
                "dt": self.task.dt, "horizon": self.task.horizon, "speed": self.options.speed,
                "agents": agents_on_page(self.task.n_agents),
                "controls": self.controls, "interventions": s.config.interventions,
                "intervention_seconds": s.config.intervention_seconds, "deadman": self.options.deadman,
                "session": str(s.folder), **self._progress()}

    def _progress(self) -> dict:
        s = self.session
        return {"demos": s.demos, "demos_per_agent": s.demos_per_agent(), "policy_version": s.version,
                "refit": self._refit_state(), "watched": s.watched,
                "scores": [{"version": v, "demos": r["demos"], "normalized_score": r["normalized_score"]}
                           for v, r in sorted(s.scores.items())],
                "episodes": ([{"kind": "demonstration", "index": ep["record"]["index"], "agents": ep["record"]["agents"],
                               "return": ep["record"]["return"]} for ep in s.episodes][-200:]
                             + self._deployments)}

    def _refit_state(self) -> str:
        if self._refit_future is not None:
            return "refitting"
        return "up to date" if self.session.version >= self.session.refits_due(self.session.demos) else "due"

    def card(self) -> dict:
        plan = self.plan
        if self.phase == "done":
            title = f"Done: {self.session.demos} demonstrations in {self.session.folder}"
        elif plan.kind == "watch":
            title = "Watch the team; hold RB (or Shift) to take over the selected robot"
        elif len(plan.drives) == 1:
            i = plan.drives[0]
            title = f"You control robot {i + 1} ({agent_colour(i)[0]})"
        else:
            title = "You control every robot: " + ", ".join(
                f"robot {i + 1} ({agent_colour(i)[0]})" for i in plan.drives)
        return {"type": "card", "phase": self.phase, "title": title, "plan": asdict(plan), "view": self.view,
                "pause_reason": self.pause_reason, **self._progress()}

    # ---- messages ---------------------------------------------------------------------------------------
    async def handle(self, client: int, msg: dict) -> None:
        kind = msg["type"]
        if kind == "input":
            self._on_input(msg)
        elif kind == "start":
            if self.phase in ("ready", "paused"):
                self._wake.set()
        elif kind == "discard":
            if self.phase in ("running", "paused", "countdown") and self.episode is not None:
                self._discard = True
                self._wake.set()
                self._input_event.set()
        elif kind == "pause":
            self._pause("paused (Start / Esc)")
        elif kind == "visibility":
            self.visibility(client, msg["hidden"])
        elif kind == "select":
            self.selected_robot = msg["robot"]
        elif kind == "view":
            await self._set_view(msg["view"])
        elif kind == "replay":
            await self._replay(client, msg["kind"], msg["index"])
        elif kind == "mapping":
            self.controls = {**self.controls, **msg["mapping"]}
            self._save_controls()
            await self.broadcast({"type": "controls", "controls": self.controls})
        elif kind == "ping":
            await self.pong(client)

    def _on_input(self, msg: dict) -> None:
        if msg.get("attempt", self.attempt) != self.attempt:
            return  # an answer to an earlier episode's state, arriving late
        now = self.clock.now()
        self.last_input_at = now
        self.last_seq = msg["seq"]
        self.last_sent = msg["sent"]
        self.last_input_tick = max(self.last_input_tick, msg["tick"])
        plan = self.plan
        if plan.kind == "watch":
            self.held = msg["hold"]
            if "robot" in msg:
                self.selected_robot = msg["robot"]
            if msg["actions"]:
                robot = self.intervention["robot"] if self.intervention else self.selected_robot
                self.person.set_input(robot, self.task.from_unit(torch.tensor(msg["actions"][0])))
        else:  # sticks arrive in the unit box; the robots take the task's units
            for agent, action in zip(plan.drives, msg["actions"]):
                self.person.set_input(agent, self.task.from_unit(torch.tensor(action, dtype=torch.float32)))
        self._input_event.set()

    def _pause(self, reason: str) -> None:
        if self.phase in ("running", "countdown"):
            self.phase = "paused"
            self.pause_reason = reason
            self.person.release()
            self._wake.clear()
            self._input_event.set()
            asyncio.ensure_future(self.broadcast(self.card()))

    async def _set_view(self, view: str) -> None:
        if self.episode is not None or self.phase not in ("ready",):
            return  # switch between episodes only
        self.view = view
        if view in ("teach", "watch"):
            self.plan = self.session.next_plan(watch=view == "watch")
        await self.broadcast(self.card())

    # ---- the main loop ----------------------------------------------------------------------------------
    async def _run(self) -> None:
        try:
            while True:
                self.phase = "ready"
                self.pause_reason = None
                self._wake.clear()
                await self.broadcast(self.card())
                await self._wait_wake()
                if self._stop_reached():
                    while not self._finished():
                        await self._poll_jobs(block=True)
                    self.phase = "done"
                    await self.broadcast(self.card())
                    self.done.set()
                    return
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

    def _stop_reached(self) -> bool:
        stop = self.options.stop_after
        return stop is not None and self.session.demos >= stop

    def _finished(self) -> bool:
        """The session has its demonstrations, and their refit and score are in."""
        return (self._stop_reached() and self._refit_future is None and not self._pending_results
                and self.session.version >= self.session.refits_due(self.session.demos)
                and not self.session.unscored_versions() and not self._score_futures)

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

    async def _countdown(self) -> bool:
        """3-2-1; False if a discard or pause came in meanwhile."""
        self.phase = "countdown"
        seconds = self.options.countdown
        end = self.clock.now() + seconds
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

    async def _poll_jobs(self, block: bool = False) -> None:
        """Take in finished refits and scores; start the next refit that is due."""
        if self._refit_future is not None and (self._refit_future.done() or block):
            result = await asyncio.wrap_future(self._refit_future)
            self._refit_future = None
            self._pending_results.append(result)
        if self._pending_results and self.episode is None:  # swap policies between episodes only
            for result in self._pending_results:
                self.session.apply_refit(result)
                self._submit_score(result["version"])
                await self.broadcast({"type": "refit", "version": result["version"], "demos": result["demos"],
                                      "seconds": result["seconds"], **self._progress()})
            self._pending_results = []
            self._maybe_refit()
        for fut in [f for f in self._score_futures if f.done()]:
            self._score_futures.remove(fut)
            score = fut.result()
            self.session.record_score(score)
            await self.broadcast({"type": "score", **score, **self._progress()})
        if block and self._refit_future is None and not self._pending_results:
            await asyncio.sleep(0.01)

    def _job_base(self) -> dict:
        s = self.session
        return {"task": self.task.name, "seed": s.config.seed, "n_agents": self.task.n_agents,
                "obs_dim": s.obs_dim, "action_dim": self.task.action_dim, "hidden": list(s.config.hidden),
                "action_low": self.task.action_low, "action_high": self.task.action_high}

    def _maybe_refit(self) -> None:
        if self._refit_future is not None or self._pending_results:
            return
        job = self.session.refit_job()
        if job is not None:
            self._refit_future = self.refits.submit(jobs.refit, {**self._job_base(), **job})

    def _submit_score(self, version: int) -> None:
        from r2bc.policies import load_policy

        path = self.session.policy_path(version)
        if not path.exists():
            return
        team, info = load_policy(path)
        job = {**self._job_base(), "version": version, "demos": info.get("demos"), "team": team.state_dict(),
               "reference": self.reference}
        self._score_futures.append(self.evaluations.submit(jobs.score, job))

    # ---- one episode ------------------------------------------------------------------------------------
    def _episode_start_message(self) -> dict:
        ep = self.episode
        return {"type": "episode_start", "attempt": self.attempt, "plan": asdict(self.plan),
                "geometry": geometry(ep.env, self.task),
                "poses": poses(ep.env), "obs": ep.obs.tolist(), "tick": ep.t, "view": [-1.25, 1.25, -1.25, 1.25]}

    async def _run_episode(self, plan: Plan) -> None:
        s, opts = self.session, self.options
        ep = LiveEpisode(self.task, plan.seed, self.person, s.team, env=self.env)
        self.episode, self._discard = ep, False
        self.attempt += 1
        self.last_input_tick = -1
        self.person.release()
        self.intervention, self.interventions = None, []
        self.held = False
        started = time.time()
        self.phase = "running"
        await self.broadcast(self._episode_start_message())
        await self.broadcast(self.card())
        period = self.task.dt / opts.speed if opts.speed > 0 else 0.0
        lockstep = opts.speed <= 0
        # the first tick comes one period after the initial state is shown, as every later tick does after the
        # state it answers: a person (or a simulated one) has that period to respond
        t_next = self.clock.now() + period
        self.last_input_at = self.clock.now()
        needs_input = bool(plan.drives)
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
                    self.last_input_at = self.clock.now()  # a fresh start: the deadman counts from here
                if lockstep:
                    if not await self._await_input(ep.t):
                        continue
                else:
                    await self.clock.sleep_until(t_next)
                    late.append(self.clock.now() - t_next)
                if self.phase != "running" or self._discard:
                    continue
                intervening = self._update_intervention(plan, ep)
                if (needs_input or intervening) and not lockstep and \
                        self.clock.now() - self.last_input_at > opts.deadman:
                    self._pause(f"no input for {opts.deadman:.1f} s (controller unplugged or page frozen?)")
                    continue
                tick_start = time.perf_counter()
                drives = torch.zeros(self.task.n_agents, dtype=torch.bool)
                if plan.kind == "watch":
                    if intervening:
                        drives[self.intervention["robot"]] = True
                    keep = drives if s.config.keep_interventions else torch.zeros_like(drives)
                    ep.tick(drives, keep, source=INTERVENTION)
                else:
                    drives[list(plan.drives)] = True
                    ep.tick(drives, source=DEMONSTRATOR)
                self.applied_seq = self.last_seq
                step_seconds.append(time.perf_counter() - tick_start)
                await self.broadcast(self._state_message(ep, plan))
                await self._poll_jobs()
                t_next += period
        finally:
            self.episode = None
        if self._discard:
            s.discard(plan, started, ep.t, reason="discarded by the demonstrator (B)")
            await self.broadcast({"type": "episode_end", "kept": False, "reason": "discarded: the same robot and "
                                  "start again", **self._progress()})
            return
        if self.intervention is not None:
            self._end_intervention(ep, "the episode ended")
        episodes, source, policy = ep.recorded()
        timing = _timing(late, step_seconds)
        record = s.record(plan, episodes, source, policy, started, self.interventions,
                          demonstrator=self.demonstrator_name, timing=timing)
        await self.broadcast({"type": "episode_end", "kept": True, "return": record["return"],
                              "success": record["success"], "steps": record["steps"], **self._progress()})
        self._maybe_refit()
        await self._poll_jobs()

    demonstrator_name = "person"
    """Recorded with each episode: who demonstrated (the teach command names a simulated person)."""

    async def _await_input(self, tick: int) -> bool:
        """Lockstep: wait for the answer to the state of ``tick``."""
        deadline = time.monotonic() + self.options.lockstep_timeout
        while self.last_input_tick < tick and self.phase == "running" and not self._discard:
            self._input_event.clear()
            try:
                await asyncio.wait_for(self._input_event.wait(), timeout=max(0.0, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                self._pause(f"no answer for {self.options.lockstep_timeout:.0f} s")
                return False
        return self.phase == "running" and not self._discard

    def _state_message(self, ep: LiveEpisode, plan: Plan) -> dict:
        msg = {"type": "state", "attempt": self.attempt, "tick": ep.t, "time_left": round((self.task.horizon - ep.t) * self.task.dt, 2),
               "poses": poses(ep.env), "obs": ep.obs.tolist(), "applied_seq": self.applied_seq,
               "applied_sent": self.last_sent, "finished": ep.finished}
        if plan.drives and len(plan.drives) == 1:
            msg["lidar"] = lidar_rays(self.task, ep.obs, plan.drives[0])
        if plan.kind == "watch":
            cfg = self.session.config
            msg["intervention"] = {"active": self.intervention is not None, "selected": self.selected_robot,
                                   "robot": self.intervention["robot"] if self.intervention else None,
                                   "seconds_left": round(self.intervention["seconds_left"], 2) if self.intervention
                                   else None, "left": cfg.interventions - len(self.interventions)
                                   - (self.intervention is not None), "of": cfg.interventions}
        return msg

    # ---- interventions (watch mode) -----------------------------------------------------------------------
    def _update_intervention(self, plan: Plan, ep: LiveEpisode) -> bool:
        """Start, continue or end a takeover; the budget (count x seconds) is enforced here, not by the page."""
        if plan.kind != "watch":
            return False
        cfg = self.session.config
        active = self.intervention
        if active is not None:
            if not self.held:
                self._end_intervention(ep, "released")
            elif active["seconds_left"] <= 1e-9:
                self._end_intervention(ep, "its seconds ran out")
        if self.intervention is None and self.held and len(self.interventions) < cfg.interventions \
                and (not self.interventions or self.interventions[-1]["end_step"] < ep.t):
            self.intervention = {"id": len(self.interventions), "robot": self.selected_robot, "start_step": ep.t,
                                 "started": time.time(), "seconds_left": cfg.intervention_seconds}
        if self.intervention is not None:
            self.intervention["seconds_left"] -= self.task.dt
            return True
        return False

    def _end_intervention(self, ep: LiveEpisode, why: str) -> None:
        it = self.intervention
        self.intervention = None
        self.person.release()
        steps = ep.t - it["start_step"]
        self.interventions.append({"id": it["id"], "robot": it["robot"], "start_step": it["start_step"],
                                   "end_step": ep.t, "seconds": round(steps * self.task.dt, 2), "ended": why})
        self.held = False

    # ---- replay -----------------------------------------------------------------------------------------
    @property
    def _deployments(self) -> list[dict]:
        """Imported deployments, for the Replay list."""
        out = []
        for i, path in enumerate(self.session.deployments()):
            meta = storage.episode_record(path)
            out.append({"kind": "deployment", "index": i, "return": meta.get("returns") or 0.0,
                        "agents": sorted({it["robot"] for it in meta.get("interventions", [])})})
        return out

    async def _replay(self, client: int, kind: str, index: int) -> None:
        """Re-simulate a recorded episode from its initial state and executed actions (the physics are
        deterministic), and send its frames to the page that asked; a deployment plays its logged poses."""
        send = self.clients.get(client)
        if send is None:
            return
        if kind == "deployment":
            from r2bc.robot.studio import replay_message

            logs = self.session.deployments()
            if not 0 <= index < len(logs):
                await send({"type": "error", "message": f"no imported deployment {index}"})
                return
            await send(replay_message(logs[index], self.task, index))
            return
        path = self.session.episode_path(index) if kind == "demonstration" else self.session.watch_path(index)
        if not path.exists():
            await send({"type": "error", "message": f"no recorded {kind} episode {index}"})
            return
        ep = storage.read_episode(path, self.task)
        env = make_env(self.task, 1)
        from r2bc.rollout import Rollout

        rollout = Rollout(self.task, env, [ep["record"]["seed"]])
        frames, geo = [poses(env)], geometry(env, self.task)
        for action in ep["action"]:
            rollout.step(action[None])
            frames.append(poses(env))
        await send({"type": "replay", "kind": kind, "index": index, "record": ep["record"], "geometry": geo,
                    "frames": frames, "dt": self.task.dt, "view": [-1.25, 1.25, -1.25, 1.25]})

    # ---- controls ---------------------------------------------------------------------------------------
    def _load_controls(self) -> dict:
        path = self.session.folder / "controls.json"
        if path.exists():
            try:
                return {**DEFAULT_CONTROLS, **json.loads(path.read_text())}
            except json.JSONDecodeError:
                log.warning("controls.json is not JSON; using the default controls")
        return dict(DEFAULT_CONTROLS)

    def _save_controls(self) -> None:
        path = self.session.folder / "controls.json"
        tmp = path.with_name("controls.json.tmp")
        tmp.write_text(json.dumps(self.controls, indent=2) + "\n")
        tmp.replace(path)


def _timing(late: list[float], step_seconds: list[float]) -> dict:
    """How the episode's ticks kept time: lateness against the deadline schedule (real time only) and the
    time one tick's step took (policies, physics, recording)."""
    def ms(values, q):
        if not values:
            return None
        ordered = sorted(values)
        return round(1000 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 3)

    return {"tick_late_max_ms": ms(late, 1.0), "tick_late_p99_ms": ms(late, 0.99),
            "step_ms_median": ms(step_seconds, 0.5), "step_ms_max": ms(step_seconds, 1.0), "ticks": len(step_seconds)}
