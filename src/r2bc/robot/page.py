"""Deployment in the page: ``r2bc deploy DIR --studio``.

The page that teaches (r2bc.studio) shows the arena live while exported policies drive the robots, and the
person at it is the supervisor: select a robot (Tab / d-pad), hold RB (or Shift) to take it over with the
stick, within the budget (``--interventions`` takeovers of ``--intervention-seconds`` each, enforced here, not
by the page); releasing, running out of seconds or input older than the deadman time hands the robot back to
its policy (r2bc.takeovers: the rule the studio's watch mode follows too). Esc, a hidden or closed page stop
every robot (zeros), since nobody is watching any more.

The deployment loop is r2bc.robot.deploy's, run in a thread (it keeps the control period with its own
deadline schedule); the page and its server are r2bc.web's (same token, cookie and Origin checks as the
studio's). What the page draws is what the tracker reports (``show_reading``): on the sim link, the perturbed
poses. Each run is logged to ``DIR/deployments/deployment_NNNNN.parquet``; the Replay view plays any of them
from their logged poses (a real deployment cannot be re-simulated), and ``r2bc teach --import-deployment``
makes a log's takeovers demonstrations of a session.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import math
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from r2bc.options import ServerOptions
from r2bc.robot.deploy import Result, StopSignal, deploy
from r2bc.storage.deployments import Tick, logs, next_log
from r2bc.storage.episodes import episode_record
from r2bc.takeovers import TakeoverBudget, Takeovers
from r2bc.tasks import make_env, reset_episodes
from r2bc.tasks.robots.profiles import ARENA, PROFILES
from r2bc.web import protocol
from r2bc.web.pages import COUNTDOWN, DEADMAN, DEFAULT_CONTROLS, Pages, action_layout, agents_on_page, cancel
from r2bc.web.launch import announce
from r2bc.web.server import PageServer, folder_token
from r2bc.web.world import VIEW, geometry, replay_message, show_reading

log = logging.getLogger("r2bc.deploy")


class PageSupervisor:
    """The person at the page as deployment's supervisor (what r2bc.robot.deploy.deploy asks of one).

    The page's input (hold, selected robot, stick in the unit box) arrives on the event loop; ``decide`` runs
    on the deployment thread; a lock keeps them apart. The takeovers follow r2bc.takeovers: one at a time, a
    fresh press starts one, releasing, running out of seconds or input older than the deadman ends it."""

    def __init__(self, budget: TakeoverBudget, task, deadman: float = DEADMAN, clock: Callable = time.monotonic):
        self.budget, self.task, self.deadman, self.clock = budget, task, deadman, clock
        self.takeovers = Takeovers(budget, task.dt)
        self._lock = threading.Lock()
        self._held, self._selected = False, 0
        self._action = np.zeros(task.action_dim)
        self._input_at = -math.inf
        self.seq, self.applied_seq, self.sent = -1, -1, 0.0

    def set_input(self, hold: bool, robot: Optional[int], action: Optional[list], seq: int, sent: float) -> None:
        with self._lock:
            self._held = hold
            if robot is not None and self.takeovers.active is None:
                self._selected = robot
            if action is not None:
                unit = torch.tensor(action, dtype=torch.float32)
                self._action = self.task.from_unit(unit).numpy().astype(np.float64)
            self._input_at = self.clock()
            self.seq, self.sent = seq, sent

    def select(self, robot: int) -> None:
        with self._lock:
            if self.takeovers.active is None:
                self._selected = robot

    def decide(self, tick: int, period: float, history: list) -> Optional[int]:
        with self._lock:
            self.applied_seq = self.seq
            stale = self.clock() - self._input_at > self.deadman
            return self.takeovers.update(tick, self._selected if self._held else None, stale=stale, by="person")

    def drive(self, obs: np.ndarray) -> np.ndarray:
        """Every robot's row is the person's stick (deploy takes the supervised robot's)."""
        with self._lock:
            return np.tile(self._action, (len(obs), 1))

    def status(self, tick: int) -> dict:
        """What the page's budget panel shows after ``tick``."""
        with self._lock:
            active = self.takeovers.active
            return {"active": active is not None, "selected": self._selected,
                    "robot": active.robot if active else None, "seconds_left": self.takeovers.seconds_left(tick),
                    "left": self.takeovers.left, "of": self.budget.count}


class DeploymentStudio(Pages):
    """What the page's server (r2bc.web.server) serves for a deployment: the page's protocol over deployment
    runs, one after another, each logged."""

    def __init__(self, controller, task, make_link: Callable[[int], object], folder: Path, steps: int,
                 budget: TakeoverBudget, seed: int = 0, link_name: str = "sim", runs: Optional[int] = None,
                 deadman: float = DEADMAN, countdown: float = COUNTDOWN):
        super().__init__()
        self.controller, self.task, self.make_link = controller, task, make_link
        self.folder = Path(folder)
        self.logs = self.folder / "deployments"
        self.steps, self.budget, self.seed = steps, budget, seed
        self.link_name, self.runs, self.deadman, self.countdown = link_name, runs, deadman, countdown
        self.phase, self.view = "ready", "watch"
        self.attempt = 0
        self.supervisor: Optional[PageSupervisor] = None
        self.stop_signal: Optional[StopSignal] = None
        self.last: Optional[Result] = None
        self.done = asyncio.Event()
        self._wake = asyncio.Event()
        self._episode_start: Optional[dict] = None
        self._main: Optional[asyncio.Task] = None
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self.controls = dict(DEFAULT_CONTROLS)
        hashes = "".join(sorted(controller.contract["sha256"].values()))
        self.weights_id = hashlib.sha256(hashes.encode()).hexdigest()[:8]
        """Names the exported weights on the page (the contract's hashes, shortened)."""

    # ---- lifecycle --------------------------------------------------------------------------------------
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._main = asyncio.create_task(self._run())

    async def close(self) -> None:
        if self.stop_signal is not None:
            self.stop_signal.stop("the studio was closed")
        await cancel(self._main)

    # ---- clients ----------------------------------------------------------------------------------------
    def greeting(self) -> list[dict]:
        return [self.hello(), self.card()] + ([self._episode_start] if self._episode_start is not None else [])

    def on_driver(self, client: int, why: str) -> None:
        log.info("page %d supervises the deployment (%s)", client, why)

    def unwatched(self, why: str) -> None:
        self._stop(f"the supervisor's page is {why}" if why == "hidden" else "the supervisor's page was closed")

    def hello(self) -> dict:
        c = self.controller.contract
        return {"type": "hello", "task": self.task.name, "mode": "deploy", "n_agents": self.task.n_agents,
                **action_layout(self.task),
                "dt": self.task.dt, "horizon": self.steps, "speed": 1.0, "controls": self.controls,
                "agents": agents_on_page(self.task.n_agents),
                "interventions": self.budget.count, "intervention_seconds": self.budget.seconds,
                "deadman": self.deadman,
                "session": f"{c.get('method', '?')} policies from {self.folder} via the {self.link_name} link",
                **self._progress()}

    def _progress(self) -> dict:
        episodes = []
        for i, path in enumerate(logs(self.logs)):
            meta = episode_record(path)
            episodes.append({"kind": "deployment", "index": i, "return": meta.get("returns") or 0.0,
                             "agents": sorted({it["robot"] for it in meta.get("interventions", [])})})
        per_robot = [0] * self.task.n_agents
        if self.last is not None:
            for it in self.last.takeovers:
                per_robot[it["robot"]] += 1
        return {"demos": len(episodes), "demos_per_agent": per_robot,
                "policy_version": self.weights_id,
                "refit": self.last.ended if self.last else "not started", "scores": [], "watched": 0,
                "episodes": episodes[-200:]}

    def card(self) -> dict:
        n = len(logs(self.logs))
        if self.phase == "done":
            title = f"Done: {n} deployments logged in {self.logs}"
        else:
            title = (f"Deployment {n + 1}: the policies drive the robots. Hold RB (or Shift) to take over the "
                     f"selected robot ({self.budget.count} × {self.budget.seconds:g} s); Esc stops every robot")
        plan = {"kind": "watch", "index": n, "round": 0, "drives": [], "seed": self.seed + n, "policy_version": 0}
        return {"type": "card", "phase": self.phase, "title": title, "plan": plan, "view": self.view,
                "pause_reason": None, **self._progress()}

    # ---- messages ---------------------------------------------------------------------------------------
    async def handle(self, client: int, msg: protocol.AnyMessage) -> None:
        kind = msg.type
        if kind == "input":
            if self.supervisor is not None and msg.attempt in (None, self.attempt):
                self.supervisor.set_input(msg.hold, msg.robot, msg.actions[0] if msg.actions else None, msg.seq,
                                          msg.sent)
        elif kind == "start":
            if self.view == "replay":
                await self.refuse(client, "Replay shows logged deployments: switch to Watch to start the robots")
            elif self.phase == "ready":
                self._wake.set()
        elif kind in ("pause", "discard"):
            self._stop("stopped by the supervisor (Esc)")
        elif kind == "visibility":
            self.visibility(client, msg.hidden)
        elif kind == "select":
            if self.supervisor is not None:
                self.supervisor.select(msg.robot)
        elif kind == "view":
            if self.phase == "ready" and msg.view in ("watch", "replay"):
                self.view = msg.view
                await self.broadcast(self.card())
        elif kind == "replay":
            await self._replay(client, msg.kind, msg.index)
        elif kind == "mapping":
            self.controls = {**self.controls, **msg.mapping}
            await self.broadcast({"type": "controls", "controls": self.controls})

    def _stop(self, reason: str) -> None:
        if self.stop_signal is not None and self.phase in ("running", "countdown"):
            log.warning("deployment stopped: %s", reason)
            self.stop_signal.stop(reason)

    # ---- runs -------------------------------------------------------------------------------------------
    async def _run(self) -> None:
        while self.runs is None or len(logs(self.logs)) < self.runs:
            self.phase = "ready"
            self._wake.clear()
            await self.broadcast(self.card())
            await self._wake.wait()
            self.stop_signal = StopSignal()
            self.phase = "countdown"
            end = time.monotonic() + self.countdown
            while time.monotonic() < end and not self.stop_signal.is_set():
                await self.broadcast({**self.card(), "countdown": round(end - time.monotonic(), 1)})
                await asyncio.sleep(min(0.5, max(0.0, end - time.monotonic())))
            if self.stop_signal.is_set():
                continue
            await self._deploy_once()
        self.phase = "done"
        await self.broadcast(self.card())
        self.done.set()

    async def _deploy_once(self) -> None:
        n = len(logs(self.logs))
        seed = self.seed + n
        self.attempt += 1
        link = self.make_link(seed)
        display = make_env(self.task, 1)
        reset_episodes(display, [seed])
        mpu = ARENA.metres_per_unit
        self.supervisor = supervisor = PageSupervisor(self.budget, self.task, self.deadman)
        first = show_reading(display, link.read(), mpu)
        self._episode_start = {"type": "episode_start", "attempt": self.attempt, "plan": self.card()["plan"],
                               "geometry": geometry(display, self.task), "poses": first, "obs": [], "tick": 0,
                               "view": VIEW}
        self.phase = "running"
        await self.broadcast(self._episode_start)
        await self.broadcast(self.card())
        attempt, loop, period = self.attempt, self._loop, self.task.dt

        def on_tick(tick: Tick) -> None:  # the deployment thread
            t = tick.tick
            msg = {"type": "state", "attempt": attempt, "tick": t + 1,
                   "poses": show_reading(display, tick.reading, mpu),
                   "time_left": round((self.steps - t - 1) * period, 2), "applied_seq": supervisor.applied_seq,
                   "applied_sent": supervisor.sent, "finished": t + 1 >= self.steps,
                   "command": np.round(tick.command, 3).tolist(), "intervention": supervisor.status(t)}
            loop.call_soon_threadsafe(lambda: asyncio.ensure_future(self.broadcast(msg)))

        path = next_log(self.logs)
        record = {"seed": seed, "link": self.link_name, "supervisor": "person at the studio page",
                  "budget": {"interventions": self.budget.count, "seconds": self.budget.seconds},
                  "weights": self.controller.contract["sha256"], "started": time.time()}
        ended: list[Result] = []
        try:
            result = await asyncio.to_thread(deploy, self.controller, link, self.task, self.steps, supervisor,
                                             realtime=True, log=path, on_tick=on_tick, stop=self.stop_signal,
                                             record=record, on_end=ended.append)
        except Exception as exc:  # deploy's finally sent the zeros and wrote the log; say why on the page
            log.exception("the deployment failed")
            result = ended[0] if ended else Result(0, supervisor.takeovers.records(), f"{type(exc).__name__}: {exc}")
            await self.broadcast({"type": "error", "message": f"deployment failed: {exc}; "
                                                              f"{result.stopped(PROFILES[self.task.robot])}"})
        finally:
            if self.link_name == "sim":
                link.close()
            self._episode_start, self.supervisor = None, None
        self.last = result
        print(f"deployment {n + 1}: {result.ticks} ticks ({result.ended}); {len(result.takeovers)} takeovers"
              + (f"; cumulative reward {result.returns:.3f}" if result.returns is not None else "")
              + f"; log {path}", flush=True)
        await self.broadcast({"type": "episode_end", "kept": True, "return": result.returns or 0.0,
                              "success": False, "steps": result.ticks, "reason": result.ended,
                              **self._progress()})

    # ---- replay -----------------------------------------------------------------------------------------
    async def _replay(self, client: int, kind: str, index: int) -> None:
        send = self.clients.get(client)
        found = logs(self.logs)
        if send is None:
            return
        if kind != "deployment" or not 0 <= index < len(found):
            await send({"type": "error", "message": f"no deployment {index} in {self.logs}"})
            return
        await send(replay_message(found[index], self.task, index))


async def serve_deployment(studio: DeploymentStudio, options: ServerOptions = ServerOptions(),
                           on_ready=None) -> None:
    """Serve the page until the runs are done or Ctrl-C."""
    server = PageServer(studio, host=options.host, port=options.port, token=folder_token(studio.folder))
    await server.start()
    try:
        await studio.start()
        announce(options.host, f"r2bc deploy: {studio.task.name} via the {studio.link_name} link", server.url,
                 "anyone on this network who has the link below can\ntake over the robots. Share it only with "
                 "the supervisor.", options.open)
        if on_ready is not None:
            on_ready(server)
        await studio.done.wait()
        await asyncio.sleep(1.0)  # let the pages receive the last card before the server goes
    finally:
        await studio.close()
        await server.stop()
