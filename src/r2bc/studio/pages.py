"""The pages connected to a studio, teaching (r2bc.studio.controller) or deploying (r2bc.robot.studio)."""

from __future__ import annotations

from typing import Awaitable, Callable

from r2bc.studio.live import agent_colour

Send = Callable[[dict], Awaitable[None]]


def agents_on_page(n_agents: int) -> list[dict]:
    """Each agent's colour name and hex, as the page's hello lists them."""
    return [{"name": agent_colour(i)[0], "color": agent_colour(i)[1]} for i in range(n_agents)]


class Pages:
    """Every connected page's send, and which pages are hidden. When nobody is left watching (the last page
    closed, or every page hidden) ``unwatched(why)`` is called: the studio pauses, a deployment stops."""

    def __init__(self):
        self.clients: dict[int, Send] = {}
        self.hidden: set[int] = set()

    def unwatched(self, why: str) -> None:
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
