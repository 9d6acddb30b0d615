"""What the page's two hosts share: the pages connected, the controls they show, the input deadman.

The page (``static/``) is served for teaching (r2bc.studio) and for deploying (r2bc.robot.page); both are a
``Pages``: the pages connected to them, which ones are hidden, and a ``handle`` for each validated message.
"""

from __future__ import annotations

import asyncio
from typing import Awaitable, Callable, Optional

from r2bc.web.world import agent_colour

Send = Callable[[dict], Awaitable[None]]

DEFAULT_PORT = 8765
"""Where the page is served unless ``--port`` says otherwise."""

COUNTDOWN = 3.0
"""Seconds of 3-2-1 before an episode (and after a pause) or a deployment starts."""

DEADMAN = 0.3
"""Seconds: a person's input older than this is no input (a stick at rest): it pauses an episode, ends a
takeover."""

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
y axis]: two pads, three sticks, as in the paper's joint demonstrations. A session saves its own."""


def agents_on_page(n_agents: int) -> list[dict]:
    """Each agent's colour name and hex, as the page's hello lists them."""
    return [{"name": agent_colour(i)[0], "color": agent_colour(i)[1]} for i in range(n_agents)]


class Pages:
    """Every connected page's send, and which pages are hidden. When nobody is left watching (the last page
    closed, or every page hidden) ``unwatched(why)`` is called: the studio pauses, a deployment stops.

    A host also has ``task`` (the page's shapes), ``connect(client, send)`` and ``handle(client, message)``."""

    def __init__(self):
        self.clients: dict[int, Send] = {}
        self.hidden: set[int] = set()

    def unwatched(self, why: str) -> None:
        raise NotImplementedError

    async def connect(self, client: int, send: Send) -> None:
        raise NotImplementedError

    async def handle(self, client: int, msg) -> None:
        """``msg``: a validated message (r2bc.web.protocol)."""
        raise NotImplementedError

    async def disconnect(self, client: int) -> None:
        self.clients.pop(client, None)
        self.hidden.discard(client)
        if not self.clients:
            self.unwatched("closed")

    def visibility(self, client: int, hidden: bool) -> None:
        if hidden:
            self.hidden.add(client)
            if self.hidden >= set(self.clients):
                self.unwatched("hidden")
        else:
            self.hidden.discard(client)

    async def broadcast(self, msg: dict) -> None:
        for send in list(self.clients.values()):
            try:
                await send(msg)
            except Exception:  # a page that went away mid-send is dropped by its own handler
                pass

    async def pong(self, client: int) -> None:
        """Answer a page's ping (it measures the round trip)."""
        send = self.clients.get(client)
        if send:
            await send({"type": "pong"})


async def cancel(task: Optional[asyncio.Task]) -> None:
    """Cancel a host's loop and wait until it has ended (whatever it ended with)."""
    if task is None:
        return
    task.cancel()
    try:
        await task
    except (asyncio.CancelledError, Exception):
        pass
