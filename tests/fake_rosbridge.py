"""A fake rosbridge v2 server for the tests: VMAS behind it stands in for the robots.

It answers advertise / subscribe / publish as rosbridge does, applies each robot's newest Twist, steps the
simulated arena at 10 Hz and publishes every subscribed pose topic as nav_msgs/Odometry (metres). Faults on
demand: ``pause_poses`` stops the poses, ``drop()`` closes every client connection (the server keeps
listening, as a restarted rosbridge would).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time

import numpy as np
import websockets


class FakeRosbridge:
    def __init__(self, sim, profile, robot_ids):
        self.sim, self.profile = sim, profile
        self.cmd_topics = {profile.cmd_vel_topic.format(id=i): k for k, i in enumerate(robot_ids)}
        self.pose_topics = {profile.pose_topic.format(id=i): k for k, i in enumerate(robot_ids)}
        self.received: list[tuple[float, dict]] = []  # (time, message) of every client message
        self.subscriptions: dict = {}
        self.clients: set = set()
        self.command = np.zeros((len(robot_ids), 2))
        self.pause_poses = False
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.ready.wait(10)

    def _run(self):
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self._main())

    async def _main(self):
        self.server = await websockets.serve(self._handle, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]
        self.ready.set()
        self.stepper = asyncio.ensure_future(self._step_loop())
        self.stopped = asyncio.get_running_loop().create_future()
        await self.stopped
        self.stepper.cancel()
        self.server.close()
        for ws in list(self.clients):
            await ws.close()
        await self.server.wait_closed()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    async def _handle(self, ws):
        self.clients.add(ws)
        try:
            async for text in ws:
                msg = json.loads(text)
                self.received.append((time.monotonic(), msg))
                if msg.get("op") == "subscribe":
                    self.subscriptions[msg["topic"]] = msg
                elif msg.get("op") == "publish" and msg["topic"] in self.cmd_topics:
                    k = self.cmd_topics[msg["topic"]]
                    self.command[k] = [msg["msg"]["linear"]["x"], msg["msg"]["angular"]["z"]]
        except websockets.ConnectionClosed:
            pass
        finally:
            self.clients.discard(ws)

    async def _step_loop(self):
        while True:
            await asyncio.sleep(0.1)
            self.sim.send(self.command.copy())
            self.sim.advance()
            if self.pause_poses:
                continue
            reading = self.sim.read()
            for topic, k in self.pose_topics.items():
                if topic not in self.subscriptions:
                    continue
                yaw = float(reading.rot[k])
                odom = {"header": {"frame_id": "world"}, "pose": {"pose": {
                    "position": {"x": float(reading.pos[k, 0]), "y": float(reading.pos[k, 1]), "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}}}
                for ws in list(self.clients):
                    try:
                        await ws.send(json.dumps({"op": "publish", "topic": topic, "msg": odom}))
                    except websockets.ConnectionClosed:
                        pass

    def drop(self):
        async def close_all():
            for ws in list(self.clients):
                await ws.close()
        asyncio.run_coroutine_threadsafe(close_all(), self.loop).result(5)

    def twists(self, since: float = 0.0) -> dict:
        """Per command topic: [(time, v, w)] of the Twists received after ``since``."""
        out = {t: [] for t in self.cmd_topics}
        for when, msg in self.received:
            if msg.get("op") == "publish" and msg["topic"] in out and when >= since:
                out[msg["topic"]].append((when, msg["msg"]["linear"]["x"], msg["msg"]["angular"]["z"]))
        return out

    def close(self):
        self.loop.call_soon_threadsafe(lambda: self.stopped.done() or self.stopped.set_result(None))
        self.thread.join(10)
