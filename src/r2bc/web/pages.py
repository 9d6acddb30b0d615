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
    """Every connected page's send, and which pages drive: one per seat.

    A seat's page is the first free-seat page to connect, or the one that took that seat last (one seat, as
    deploying and most teaching have: the first page drives, a page that takes control takes it over). With K
    seats (``r2bc teach --teachers K``) each page that connects claims the first free seat; a page holds one
    seat at most. Any other page is a viewer: it is shown everything, but what it sends that acts
    (``protocol.DRIVING``: input, start, discard, pause, ...) is refused — a second tab's idle sticks never
    reach a demonstration. When a seat's page closes or hides ``unwatched(why)`` is called (the studio pauses, a
    deployment stops); a viewer, if there is one, takes the freed seat.

    A host also has ``task`` (the page's shapes), ``greeting()`` (what a page is sent when it connects),
    ``handle(client, message)`` for a driving page's messages (``seat_of(client)``: its seat), and may log
    ``on_driver(client, why)``."""

    def __init__(self, seats: int = 1):
        self.clients: dict[int, Send] = {}
        self.drivers: list[Optional[int]] = [None] * seats
        """The page of each seat (None: empty)."""

    @property
    def driver(self) -> Optional[int]:
        """The page of the first seat (the only one, but with several teachers)."""
        return self.drivers[0]

    def seat_of(self, client: int) -> Optional[int]:
        return self.drivers.index(client) if client in self.drivers else None

    def unwatched(self, why: str) -> None:
        raise NotImplementedError

    def greeting(self) -> list[dict]:
        raise NotImplementedError

    async def handle(self, client: int, msg) -> None:
        """A validated message (r2bc.web.protocol) from a driving page."""
        raise NotImplementedError

    def on_driver(self, client: int, why: str) -> None:
        """The page ``client`` drives from now on (``why``: first page, took control)."""

    def personal(self, msg: dict, client: int) -> dict:
        """``msg`` as page ``client`` is sent it (a host with seats tells each page its own robot)."""
        return msg

    async def connect(self, client: int, send: Send) -> None:
        self.clients[client] = send
        if None in self.drivers:
            seat = self.drivers.index(None)
            self._drive(client, seat, "the first page to connect" if len(self.drivers) == 1 else
                        f"claimed seat {seat + 1}")
        for msg in self.greeting():
            await send(self.personal(msg, client))
        await send(self.role(client))

    def role(self, client: int) -> dict:
        seat = self.seat_of(client)
        return {"type": "role", "driving": seat is not None, "seat": seat, "seats": len(self.drivers),
                "pages": len(self.clients)}

    def _drive(self, client: int, seat: int, why: str) -> None:
        held = self.seat_of(client)
        if held is not None:
            self.drivers[held] = None
        self.drivers[seat] = client
        self.on_driver(client, why)

    async def receive(self, client: int, msg) -> None:
        """A validated message from page ``client``: a driving page's go to ``handle``; a viewer's that would
        act are refused (its input, 30 times a second, silently)."""
        send = self.clients.get(client)
        if msg.type == "ping":
            if send:
                await send({"type": "pong", "sent": msg.sent})
        elif msg.type == "take_control":
            await self._take_control(client, msg.seat)
        elif msg.type in protocol.DRIVING and self.seat_of(client) is None:
            if msg.type not in ("input", "visibility") and send:
                await send({"type": "error", "message": f"refused: {VIEWER}"})
        else:
            await self.handle(client, msg)

    async def _take_control(self, client: int, seat: Optional[int]) -> None:
        if seat is None:  # the first free seat, else the first (one seat: take it over)
            seat = self.drivers.index(None) if None in self.drivers else 0
        if seat >= len(self.drivers):
            await self.refuse(client, f"there is no seat {seat + 1}: this session has {len(self.drivers)}")
            return
        if self.drivers[seat] != client:
            self._drive(client, seat, "took control")
            await asyncio.gather(*(self._send(c, self.role(c)) for c in list(self.clients)))

    async def disconnect(self, client: int) -> None:
        self.clients.pop(client, None)
        seat = self.seat_of(client)
        if seat is None:
            return
        self.drivers[seat] = None
        self.unwatched("closed")
        viewers = [c for c in self.clients if self.seat_of(c) is None]
        if viewers:  # a page reopened before the old one's socket closed: the oldest viewer takes the seat
            self._drive(viewers[0], seat, "the page that drove closed")
            await self._send(viewers[0], self.role(viewers[0]))

    def visibility(self, client: int, hidden: bool) -> None:
        if hidden and self.seat_of(client) is not None:  # a viewer's hidden tab changes nothing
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
            await self._send(client, self.personal(msg, client))


async def cancel(task: Optional[asyncio.Task]) -> None:
    """Cancel a host's loop and wait until it has ended (whatever it ended with)."""
    if task is None:
        return
    task.cancel()
    try:
        await task
    except (asyncio.CancelledError, Exception):
        pass
