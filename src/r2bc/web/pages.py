"""What the page's two hosts share: the pages connected and which one drives, the controls they show, the input
deadman.

The page (``static/``) is served for teaching (r2bc.studio) and for deploying (r2bc.robot.page); both are a
``Pages``: the pages connected to them, the one that drives, and a ``handle`` for each validated message.
"""

from __future__ import annotations

import asyncio
from typing import Awaitable, Callable, Optional

from r2bc.web import protocol
from r2bc.web.world import agent_colour

Send = Callable[[dict], Awaitable[None]]

DEFAULT_PORT = 8765
"""Where the page is served unless ``--port`` says otherwise."""

COUNTDOWN = 3.0
"""Seconds of 3-2-1 before an episode (and after a pause) or a deployment starts."""

DEADMAN = 0.3
"""Seconds: a person's input older than this is no input (a stick at rest): it pauses an episode, ends a
takeover. Silence, not delay: any input of the page counts, late or not (the page sends 30 a second)."""

SLOW_LINK_MS = 150.0
"""A round trip above this (ms) is a slow network, which the page says (and r2bc aligns the labels for)."""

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


def action_layout(task) -> dict:
    """What the page needs to turn sticks into actions: each agent's layout (holonomic or forward-turn) and number
    of actions, the padded width every agent's actions are sent at, and the actions' names."""
    return {"controls_layout": task.controls, "controls_layouts": [task.controls_of(i) for i in range(task.n_agents)],
            "action_sizes": list(task.action_sizes), "action_dim": task.action_dim,
            "action_units": list(task.action_units)}


def agents_on_page(n_agents: int) -> list[dict]:
    """Each agent's colour name and hex, as the page's hello lists them."""
    return [{"name": agent_colour(i)[0], "color": agent_colour(i)[1]} for i in range(n_agents)]


VIEWER = ("this page watches: another page drives the session (press Take control to drive from here)")


class Pages:
    """Every connected page's send, and which one drives.

    One page drives: the first to connect, or the one that took control last. Any other page is a viewer: it
    is shown everything, but what it sends that acts (``protocol.DRIVING``: input, start, discard, pause, ...)
    is refused — a second tab's idle sticks never reach a demonstration. When the driving page closes or hides
    ``unwatched(why)`` is called: the studio pauses, a deployment stops.

    A host also has ``task`` (the page's shapes), ``greeting()`` (what a page is sent when it connects),
    ``handle(client, message)`` for the driver's messages, and may log ``on_driver(client, why)``."""

    def __init__(self):
        self.clients: dict[int, Send] = {}
        self.driver: Optional[int] = None

    def unwatched(self, why: str) -> None:
        raise NotImplementedError

    def greeting(self) -> list[dict]:
        raise NotImplementedError

    async def handle(self, client: int, msg) -> None:
        """A validated message (r2bc.web.protocol) from the driving page."""
        raise NotImplementedError

    def on_driver(self, client: int, why: str) -> None:
        """The page ``client`` drives from now on (``why``: first page, took control)."""

    async def connect(self, client: int, send: Send) -> None:
        self.clients[client] = send
        if self.driver is None:
            self._drive(client, "the first page to connect")
        for msg in self.greeting():
            await send(msg)
        await send(self.role(client))

    def role(self, client: int) -> dict:
        return {"type": "role", "driving": client == self.driver, "pages": len(self.clients)}

    def _drive(self, client: int, why: str) -> None:
        self.driver = client
        self.on_driver(client, why)

    async def receive(self, client: int, msg) -> None:
        """A validated message from page ``client``: the driver's go to ``handle``; a viewer's that would act
        are refused (its input, 30 times a second, silently)."""
        send = self.clients.get(client)
        if msg.type == "ping":
            if send:
                await send({"type": "pong", "sent": msg.sent})
        elif msg.type == "take_control":
            if client != self.driver:
                self._drive(client, "took control")
                await asyncio.gather(*(self._send(c, self.role(c)) for c in list(self.clients)))
        elif msg.type in protocol.DRIVING and client != self.driver:
            if msg.type not in ("input", "visibility") and send:
                await send({"type": "error", "message": f"refused: {VIEWER}"})
        else:
            await self.handle(client, msg)

    async def disconnect(self, client: int) -> None:
        self.clients.pop(client, None)
        if client == self.driver:
            self.driver = None
            self.unwatched("closed")
            if self.clients:  # a page reopened before the old one's socket closed: the oldest left drives
                successor = next(iter(self.clients))
                self._drive(successor, "the page that drove closed")
                await self._send(successor, self.role(successor))

    def visibility(self, client: int, hidden: bool) -> None:
        if hidden and client == self.driver:  # a viewer's hidden tab changes nothing
            self.unwatched("hidden")

    async def refuse(self, client: int, reason: str) -> None:
        """Tell the page why what it asked for was not done."""
        await self._send(client, {"type": "error", "message": reason})

    async def _send(self, client: int, msg: dict) -> None:
        send = self.clients.get(client)
        if send is not None:
            try:
                await send(msg)
            except Exception:  # a page that went away mid-send is dropped by its own handler
                pass

    async def broadcast(self, msg: dict) -> None:
        for client in list(self.clients):
            await self._send(client, msg)


async def cancel(task: Optional[asyncio.Task]) -> None:
    """Cancel a host's loop and wait until it has ended (whatever it ended with)."""
    if task is None:
        return
    task.cancel()
    try:
        await task
    except (asyncio.CancelledError, Exception):
        pass
