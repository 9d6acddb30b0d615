"""A fault-injecting fake rosbridge v2 server for the tests: VMAS behind it stands in for the robots.

It answers advertise / subscribe / publish as rosbridge does, applies each robot's newest Twist, steps the
simulated arena at 10 Hz and publishes every subscribed pose topic as nav_msgs/Odometry (metres), stamped with
the tracker's clock (``time.time() + tracker_clock``). It records every client message with its arrival time on
the system-wide monotonic clock, so times measured here compare with other processes'. The robots model HeRo's
firmware: a robot whose last Twist is older than ``command_timeout`` stops on its own.

Faults, each set from the test while the server runs:
- ``pause_poses``: the tracker stops publishing;
- ``stamp_lag``: stamps that many seconds old (a tracker lagging behind);
- ``freeze``: the tracker re-sends its last pose with new stamps (frozen);
- ``noise``: tracking noise (m) on every position;
- ``bunch``: every other period's poses held back a period and sent in pairs 2 ms apart, each with its own stamp;
- ``stamped``: False sends no header stamps (arrival time is then all the client has);
- ``wrong_topic``: poses go to another topic than the one subscribed;
- ``tracker_clock``: the tracker's clock that many seconds ahead of this machine's;
- ``ghost``: (k, j) publishes robot j's pose on robot k's topic too, 5 ms after robot k's own (a second marker
  under one id);
- ``silent_topics``: pose topics that publish nothing (an id never published, a topic that appears late);
- ``sent_log`` says when each period's poses went out and which fault they carried;
- ``inject(text)``: a raw message to every client (malformed JSON, wrong types, rosbridge status);
- ``drop()``: close every connection, keep listening (a restarted rosbridge);
- ``stop_listening()``: close every connection and the listening socket (rosbridge gone).

``python -m r2bc.testing.fake_rosbridge PORT_FILE RECORD_FILE`` runs one in its own process (for faults only another
process can suffer: SIGSTOP), writing its port to PORT_FILE and every client message to RECORD_FILE as JSON lines.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import threading
import time

import numpy as np
import websockets


class FakeRosbridge:
    def __init__(self, sim, profile, robot_ids, record_file=None, port: int = 0):
        self.sim, self.profile = sim, profile
        self.cmd_topics = {profile.cmd_vel_topic.format(id=i): k for k, i in enumerate(robot_ids)}
        self.pose_topics = {profile.pose_topic.format(id=i): k for k, i in enumerate(robot_ids)}
        self.received: list[tuple[float, dict]] = []  # (monotonic time, message) of every client message
        self.record_file = record_file
        self.subscriptions: dict = {}
        self.clients: set = set()
        self.command = np.zeros((len(robot_ids), 2))
        self.command_at = np.full(len(robot_ids), -math.inf)
        self.pause_poses = self.freeze = self.bunch = self.wrong_topic = False
        self.stamped, self.stamp_lag, self.noise, self.tracker_clock = True, 0.0, 0.0, 0.0
        self.ghost = None
        self.silent_topics: set = set()
        self.rng = np.random.default_rng(0)
        self.last_poses: dict = {}
        self.sent_log: list[tuple[float, str]] = []  # (monotonic time, "pose" | "frozen" | "lagged") per period
        self.held: list = []
        self.port = port
        self.loop = asyncio.new_event_loop()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        self.ready.wait(10)

    def _run(self):
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self._main())

    async def _main(self):
        self.server = await websockets.serve(self._handle, "127.0.0.1", self.port)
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
                now = time.monotonic()
                self.received.append((now, msg))
                if self.record_file is not None:
                    self.record_file.write(json.dumps({"t": now, "msg": msg}) + "\n")
                    self.record_file.flush()
                if msg.get("op") == "subscribe":
                    self.subscriptions[msg["topic"]] = msg
                elif msg.get("op") == "publish" and msg["topic"] in self.cmd_topics:
                    k = self.cmd_topics[msg["topic"]]
                    self.command[k] = [msg["msg"]["linear"]["x"], msg["msg"]["angular"]["z"]]
                    self.command_at[k] = now
        except websockets.ConnectionClosed:
            pass
        finally:
            self.clients.discard(ws)

    def _odometry(self, pos, yaw: float, stamp: float) -> dict:
        odom = {"header": {"frame_id": "world"}, "pose": {"pose": {
            "position": {"x": float(pos[0]), "y": float(pos[1]), "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}}}
        if self.stamped:
            secs = math.floor(stamp)
            odom["header"]["stamp"] = {"secs": secs, "nsecs": int((stamp - secs) * 1e9)}
        return odom

    async def _send_all(self, text: str) -> None:
        for ws in list(self.clients):
            try:
                await ws.send(text)
            except websockets.ConnectionClosed:
                pass

    async def _step_loop(self):
        while True:
            await asyncio.sleep(0.1)
            timed_out = time.monotonic() - self.command_at > self.profile.command_timeout  # the firmware's rule
            self.sim.send(np.where(timed_out[:, None], 0.0, self.command))
            self.sim.advance()
            if self.pause_poses:
                continue
            reading = self.sim.read()
            stamp = time.time() + self.tracker_clock - self.stamp_lag
            poses = []
            for topic, k in self.pose_topics.items():
                if topic not in self.subscriptions or topic in self.silent_topics:
                    continue
                if self.freeze and topic in self.last_poses:
                    pos, yaw = self.last_poses[topic]
                else:
                    pos = reading.pos[k] + (self.rng.normal(0, self.noise, 2) if self.noise else 0.0)
                    yaw = float(reading.rot[k])
                self.last_poses[topic] = (pos, yaw)
                name = topic + "_raw" if self.wrong_topic else topic
                poses.append((name, self._odometry(pos, yaw, stamp)))
            if self.ghost is not None:
                k, j = self.ghost
                ghost = (list(self.pose_topics)[k], self._odometry(reading.pos[j], float(reading.rot[j]), stamp + 0.005))
            kind = "frozen" if self.freeze else "lagged" if self.stamp_lag else "ghost" if self.ghost else "pose"
            self.sent_log.append((time.monotonic(), kind))
            if self.bunch:  # every other period's poses wait for the next and go 2 ms before that period's
                if not self.held:
                    self.held = poses
                    continue
                held, self.held = self.held, []
                for topic, odom in held:
                    await self._send_all(json.dumps({"op": "publish", "topic": topic, "msg": odom}))
                await asyncio.sleep(0.002)
            for topic, odom in poses:
                await self._send_all(json.dumps({"op": "publish", "topic": topic, "msg": odom}))
            if self.ghost is not None:
                await asyncio.sleep(0.005)
                await self._send_all(json.dumps({"op": "publish", "topic": ghost[0], "msg": ghost[1]}))

    def _call(self, coroutine_function):
        asyncio.run_coroutine_threadsafe(coroutine_function(), self.loop).result(5)

    def inject(self, text: str) -> None:
        self._call(lambda: self._send_all(text))

    def drop(self):
        async def close_all():
            for ws in list(self.clients):
                await ws.close()
        self._call(close_all)

    def stop_listening(self):
        async def close_everything():
            self.server.close()
            for ws in list(self.clients):
                await ws.close()
        self._call(close_everything)

    def twists(self, since: float = 0.0) -> dict:
        """Per command topic: [(time, v, w)] of the Twists received after ``since``."""
        return twists_of(self.received, self.cmd_topics, since)

    def close(self):
        self.loop.call_soon_threadsafe(lambda: self.stopped.done() or self.stopped.set_result(None))
        self.thread.join(10)


def twists_of(received, cmd_topics, since: float = 0.0) -> dict:
    """Per command topic of ``cmd_topics`` (any iterable of topic names): [(time, v, w)] received after ``since``."""
    out = {t: [] for t in cmd_topics}
    for when, msg in received:
        if msg.get("op") == "publish" and msg["topic"] in out and when >= since:
            out[msg["topic"]].append((when, msg["msg"]["linear"]["x"], msg["msg"]["angular"]["z"]))
    return out


def all_zero_at(twists: dict, after: float) -> float:
    """The first time after ``after`` from which every robot's Twists are zero to the end (inf if never)."""
    times = []
    for got in twists.values():
        nonzero = [t for t, v, w in got if (v, w) != (0.0, 0.0)]
        zeros = [t for t, v, w in got if (v, w) == (0.0, 0.0) and t >= after and (not nonzero or t > nonzero[-1])]
        if not zeros:
            return math.inf
        times.append(zeros[0])
    return max(times)


if __name__ == "__main__":  # its own process: python -m r2bc.testing.fake_rosbridge PORT_FILE RECORD_FILE
    import signal

    from r2bc.robot.links import SimLink
    from r2bc.tasks import get_task
    from r2bc.tasks.robots.profiles import HERO

    port_file, record = sys.argv[1], open(sys.argv[2], "w")
    server = FakeRosbridge(SimLink(get_task("robot_navigation"), seed=5), HERO, ["1", "2", "3"], record_file=record)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with open(port_file + ".tmp", "w") as f:
        f.write(str(server.port))
    import os

    os.replace(port_file + ".tmp", port_file)
    stop.wait()
    server.close()
    record.close()
