"""A simulated person at the studio: a demonstrator driving through the page's own messages.

It connects to the websocket as the page does (same origin, same token cookie), presses A on each card,
answers every state of an episode with the actions of the robots it drives, and is otherwise the same
``Demonstrator`` object that drives the batched rollout — so a session it teaches gives the demonstrations that
``r2bc train`` gives with the same demonstrator, which is the studio's test of being Algorithm 1.
"""

from __future__ import annotations

import asyncio
import json
import time

import torch
import websockets

from r2bc.demonstrators import Demonstrator
from r2bc.web.server import COOKIE


async def drive(ws_url: str, origin: str, token: str, demonstrator: Demonstrator, task,
                stop: asyncio.Event | None = None, seat: int | None = None) -> int:
    """Teach until ``stop`` is set or the studio says it is done; returns the number of inputs sent. ``seat``:
    take that teacher seat (several teachers: each simulated person its own)."""
    seq, attempt, plan = 0, None, None
    async with websockets.connect(ws_url, origin=origin, additional_headers={"Cookie": f"{COOKIE}={token}"},
                                  max_size=2**22) as ws:
        if seat is not None:
            await ws.send(json.dumps({"type": "take_control", "seat": seat}))

        async def answer(obs: list, tick: int) -> None:
            nonlocal seq
            drives = torch.zeros(1, 1, task.n_agents, dtype=torch.bool)
            drives[0, 0, list(plan["drives"])] = True
            # asked whether or not its robot moves, as a person watches the screen either way (and as
            # r2bc.turns.Teachers asks every seat): a simulated person's reaction history stays its own
            actions = demonstrator.act(torch.tensor(obs, dtype=torch.float32)[None, None], drives)[0, 0]
            if not plan["drives"]:
                return
            actions = task.to_unit(actions)  # the page sends sticks in the unit box
            seq += 1
            await ws.send(json.dumps({"type": "input", "seq": seq, "tick": tick, "attempt": attempt,
                                      "sent": time.monotonic() * 1000,
                                      "actions": [actions[i].tolist() for i in plan["drives"]]}))

        while stop is None or not stop.is_set():
            try:
                text = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:
                break
            msg = json.loads(text)
            kind = msg["type"]
            if kind == "card":
                if msg["phase"] == "done":
                    break
                if msg["phase"] == "ready" and msg["plan"]["kind"] == "demonstration":
                    await ws.send(json.dumps({"type": "start"}))
            elif kind == "episode_start":
                attempt, plan = msg["attempt"], msg["plan"]
                demonstrator.start(torch.tensor([[plan["seed"]]]))
                await answer(msg["obs"], msg["tick"])
            elif kind == "state" and msg["attempt"] == attempt and not msg["finished"]:
                await answer(msg["obs"], msg["tick"])
    return seq
