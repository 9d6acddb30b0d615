"""Helpers for the studio tests: in-process workers, a fake clock, and an in-process demonstrator client."""

from __future__ import annotations

import asyncio
from concurrent.futures import Future

import torch

from r2bc.studio.timing import Clock
from r2bc.web.protocol import validate


async def send(host, client: int, message: dict) -> None:
    """What the server does with a page's message: validate it (r2bc.web.protocol), then hand it to the host."""
    await host.receive(client, validate(message, host.task.n_agents, host.task.action_dim)[0])


class InlineWorker:
    """Runs each job at once, in this process (the tests' stand-in for a worker process)."""

    def __init__(self):
        self.jobs = []

    def submit(self, fn, job):
        self.jobs.append(fn.__name__)
        fut = Future()
        try:
            fut.set_result(fn(job))
        except Exception as exc:  # pragma: no cover - surfaced by the test that waits on it
            fut.set_exception(exc)
        return fut

    def close(self):
        pass


class FakeClock(Clock):
    """Time moves only when the loop sleeps: a 10 s episode takes no wall time."""

    def __init__(self):
        self.t = 1000.0

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)
        await asyncio.sleep(0)


class Client:
    """A page in the same process: records what it is sent, and (with a demonstrator) presses A on each
    card and answers each state as the simulated person's websocket client does."""

    def __init__(self, studio, demonstrator=None, cid: int = 1, auto_start: bool = True):
        self.studio, self.demonstrator, self.cid, self.auto_start = studio, demonstrator, cid, auto_start
        self.messages: list[dict] = []
        self.attempt, self.plan, self.seq = None, None, 0
        self.answer = True
        self.hook = None  # called with each message before the client reacts (tests inject actions here)

    async def send(self, msg: dict) -> None:
        self.messages.append(msg)
        if self.hook is not None:
            await self.hook(self, msg)
        kind = msg["type"]
        if kind == "card" and msg["phase"] == "ready" and self.auto_start:
            await send(self.studio, self.cid, {"type": "start"})
        elif kind == "episode_start":
            self.attempt, self.plan = msg["attempt"], msg["plan"]
            if self.demonstrator is not None:
                self.demonstrator.start(torch.tensor([[self.plan["seed"]]]))
            await self._answer(msg)
        elif kind == "state" and msg["attempt"] == self.attempt and not msg["finished"]:
            await self._answer(msg)

    async def _answer(self, msg: dict) -> None:
        if not self.answer or self.demonstrator is None or not self.plan["drives"]:
            return
        n = len(msg["obs"])
        drives = torch.zeros(1, 1, n, dtype=torch.bool)
        drives[0, 0, list(self.plan["drives"])] = True
        actions = self.demonstrator.act(torch.tensor(msg["obs"])[None, None], drives)[0, 0]
        self.seq += 1
        await send(self.studio, self.cid, {"type": "input", "seq": self.seq, "tick": msg["tick"],
                                            "attempt": self.attempt, "sent": 0.0, "hold": False,
                                            "actions": [actions[i].tolist() for i in self.plan["drives"]]})

    def of_type(self, kind: str) -> list[dict]:
        return [m for m in self.messages if m["type"] == kind]


def with_server(folder, body, options=None):
    """Run ``await body(server, studio)`` with a navigation studio (person, hidden 16x16, refits and scores
    inline) served on a free port; the server and the studio are closed after it."""
    from r2bc.session import Session, SessionConfig
    from r2bc.studio.studio import Studio
    from r2bc.studio.timing import StudioOptions
    from r2bc.web.server import PageServer

    async def main():
        studio = Studio(Session(folder, SessionConfig(hidden=(16, 16))), options or StudioOptions(countdown=0.0),
                        refits=InlineWorker(), evaluations=InlineWorker())
        server = PageServer(studio, port=0)
        await server.start()
        await studio.start()
        try:
            return await body(server, studio)
        finally:
            await server.stop()
            await studio.close()

    return asyncio.run(main())
