"""``RosbridgeLink``: the robots through a rosbridge v2 server (JSON over a websocket; reaches ROS 1 and ROS 2).

It advertises and publishes a geometry_msgs/Twist per robot and subscribes to each robot's pose
(nav_msgs/Odometry or geometry_msgs/PoseStamped) with a throttle and a queue of one (rosbridge queues otherwise
grow to seconds of backlog). Poses go to r2bc.robot.tracking with their header stamps (ROS 1 ``secs``/``nsecs``
or ROS 2 ``sec``/``nanosec``), which estimates velocities, ages and frozen trackers; Odometry's own twist is
ignored, since an overhead tracker's often carries none.

Health: every read (each control period) pings the server, and a ping unanswered for 0.5 s means the server
stopped answering (frozen, unplugged): the link is lost at the next read, within 0.6 s; rosbridge's ``status`` messages are logged and kept; every malformed message is refused and
counted by reason and never stops the reader; ``wait_for_poses`` makes a run start only once every subscribed
topic has delivered for a second in which the tracker's clock agreed with ours (r2bc.robot.tracking) and no pose
jumped, and names what did not. Every failure to connect or to start is a ``LinkError``: one line.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections import Counter
from contextlib import ExitStack
from typing import Optional

import numpy as np

from r2bc.robot.links import LinkLost
from r2bc.robot.tracking import Tracking, TrackingSettings
from r2bc.tasks.robots.observe import Reading

log = logging.getLogger("r2bc.rosbridge")

PING_TIMEOUT = 0.5  # s without an answer to a ping: the server stopped answering


class LinkError(ValueError):
    """The robots cannot be reached: a one-line reason."""


def check_url(url: str) -> str:
    if not (url.startswith("ws://") or url.startswith("wss://")) or len(url.split("://", 1)[1]) == 0:
        raise LinkError(f"--url must be a websocket URL such as ws://localhost:9090 (rosbridge's default), "
                        f"got {url!r}")
    return url


def connect(url: str, timeout: float):
    """A websocket to ``url``; every way this fails is a LinkError."""
    import websockets
    from websockets.sync.client import connect as ws_connect

    check_url(url)
    try:
        # the link pings on every read (RosbridgeLink.read), so the library's own keepalive is off
        return ws_connect(url, open_timeout=timeout, ping_interval=None, close_timeout=0.5, max_size=2**20,
                          proxy=None, compression=None)
    except ConnectionRefusedError:
        raise LinkError(f"nothing listens at {url}: is rosbridge running there (ros2 launch rosbridge_server "
                        f"rosbridge_websocket_launch.xml)?") from None
    except socket.gaierror:
        raise LinkError(f"unknown host in {url}") from None
    except websockets.exceptions.InvalidURI as exc:
        raise LinkError(f"not a websocket URL: {exc}") from None
    except TimeoutError:
        raise LinkError(f"{url} accepted the connection but did not complete the websocket handshake within "
                        f"{timeout:g} s: is it a rosbridge server?") from None
    except (OSError, websockets.exceptions.WebSocketException) as exc:
        raise LinkError(f"cannot connect to {url}: {type(exc).__name__}: {exc}") from None


def _yaw(q: dict) -> float:
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _stamp(msg: dict) -> Optional[float]:
    """The header's stamp in seconds (ROS 1 or ROS 2 field names), or None without one."""
    header = msg.get("header")
    if header is None or header.get("stamp") is None:
        return None
    stamp = header["stamp"]
    secs = stamp.get("secs", stamp.get("sec"))
    nsecs = stamp.get("nsecs", stamp.get("nanosec", 0))
    if secs is None:
        raise ValueError("a stamp without seconds")
    value = float(secs) + float(nsecs) * 1e-9
    return value if value > 0 else None  # ROS's zero stamp means "not stamped"


def _twist(topic: str, v: float, w: float) -> str:
    """rosbridge's publish of a geometry_msgs/Twist: forward velocity v (m/s), turn rate w (rad/s)."""
    return json.dumps({"op": "publish", "topic": topic, "msg": {"linear": {"x": float(v), "y": 0.0, "z": 0.0},
                                                                "angular": {"x": 0.0, "y": 0.0, "z": float(w)}}})


def send_zeros(url: str, profile, robot_ids: list, timeout: float = 1.0) -> bool:
    """Zeros to every robot of ``robot_ids`` over a connection of its own (a start that was refused, perhaps
    before the link was made); whether the server confirmed it has them (answered a ping sent after them)."""
    try:
        with connect(url, timeout) as ws:
            for i in robot_ids:
                topic = profile.cmd_vel_topic.format(id=i)
                ws.send(json.dumps({"op": "advertise", "topic": topic, "type": "geometry_msgs/Twist"}))
                ws.send(_twist(topic, 0.0, 0.0))
            return ws.ping().wait(PING_TIMEOUT + 0.5)
    except Exception:  # LinkError: nothing to reach the robots with
        return False


class RosbridgeLink:
    """rosbridge v2 client (module docstring). ``robot_ids``: the ids in the profile's topic templates;
    ``clock_offset``: our clock minus the tracker's, as stated (0: synchronised clocks), checked at start."""

    def __init__(self, url: str, robot_ids: list, profile, goals: Optional[np.ndarray] = None,
                 box_topic: Optional[str] = None, box_goal: Optional[np.ndarray] = None, throttle_ms: int = 50,
                 pose_type: str = "nav_msgs/Odometry", connect_timeout: float = 5.0,
                 clock_offset: float = 0.0, settings: TrackingSettings = TrackingSettings()):
        self.url, self.ids, self.profile = url, list(robot_ids), profile
        self._connections = ExitStack()
        self.cmd_topics = [profile.cmd_vel_topic.format(id=i) for i in self.ids]
        self.pose_topics = [profile.pose_topic.format(id=i) for i in self.ids]
        self.box_topic, self.goals, self.box_goal = box_topic, goals, box_goal
        self.tracking = Tracking(self.pose_topics + ([box_topic] if box_topic else []), profile, settings,
                                 clock_offset)
        self.measured_offset: Optional[float] = None
        self.lock = threading.Lock()
        self.lost: Optional[str] = None
        self.lost_at: Optional[float] = None
        self.refused: Counter = Counter()
        self.statuses: list[dict] = []
        self.messages = 0
        self._ping = None
        self.unanswered = False
        self.ws = self._connections.enter_context(connect(url, connect_timeout))
        self._setup(throttle_ms, pose_type)
        self.reader = threading.Thread(target=self._read_loop, name="rosbridge-reader", daemon=True)
        self.reader.start()

    def _advertise(self) -> None:
        for topic in self.cmd_topics:
            self.ws.send(json.dumps({"op": "advertise", "topic": topic, "type": "geometry_msgs/Twist"}))

    def _setup(self, throttle_ms: int, pose_type: str) -> None:
        self._advertise()
        for topic in self.tracking.names:
            # newest only: a queue of one, throttled to about the control rate
            self.ws.send(json.dumps({"op": "subscribe", "topic": topic, "type": pose_type,
                                     "throttle_rate": throttle_ms, "queue_length": 1}))

    def _read_loop(self) -> None:
        ws = self.ws
        try:
            for text in ws:
                self.messages += 1
                try:
                    self._on_message(text)
                except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
                    self.refused[f"malformed ({type(exc).__name__})"] += 1  # never the end of the reader
        except Exception as exc:  # the connection closed or broke
            if ws is self.ws:
                self._lose(f"{type(exc).__name__}: {exc}")
        else:
            if ws is self.ws:
                self._lose("the rosbridge server closed the connection")

    def _on_message(self, text) -> None:
        arrival = time.time()
        msg = json.loads(text)
        if not isinstance(msg, dict):
            self.refused["not a JSON object"] += 1
            return
        op = msg.get("op")
        if op == "status":  # rosbridge's own warnings: an unknown type, a topic it cannot subscribe ...
            entry = {"time": arrival, "level": str(msg.get("level", "")), "msg": str(msg.get("msg", ""))}
            self.statuses.append(entry)
            del self.statuses[:-100]
            log.warning("rosbridge %s: %s", entry["level"] or "status", entry["msg"])
            return
        if op != "publish" or msg.get("topic") not in self.tracking.bodies:
            self.refused["not a pose on a subscribed topic"] += 1
            return
        body = msg["msg"]
        stamp = _stamp(body)
        pose = body["pose"]
        pose = pose.get("pose", pose)  # Odometry nests pose.pose; PoseStamped has pose
        p = pose["position"]
        with self.lock:  # a refused pose (implausible, out of order) is counted by the estimator
            self.tracking.pose(msg["topic"], [float(p["x"]), float(p["y"])], _yaw(pose.get("orientation", {})),
                               stamp, arrival)

    def wait_for_poses(self, timeout: float = 2.0) -> None:
        """Return once every subscribed topic has delivered for ``clock_window`` seconds with the tracker's clock
        within the tolerance of the stated offset, no pose jumping and every pose fresh; otherwise a LinkError
        that names what is wrong."""
        deadline = time.monotonic() + timeout
        while True:
            if self.lost:
                raise LinkError(f"the rosbridge server at {self.url} went away before any pose: {self.lost}")
            with self.lock:
                missing = self.tracking.missing()
            if not missing:
                break
            if time.monotonic() > deadline:
                status = f"; rosbridge said: {self.statuses[-1]['msg']}" if self.statuses else ""
                raise LinkError(f"no pose on {', '.join(missing)} within {timeout:g} s (is the tracker publishing "
                                f"there? the profile's pose_topic is {self.profile.pose_topic!r}; --pose-timeout "
                                f"waits longer){status}")
            time.sleep(0.01)
        time.sleep(self.tracking.settings.clock_window)  # the clocks and the poses' motion, judged over a window
        if self.lost:
            raise LinkError(f"the rosbridge server at {self.url} went away at the start: {self.lost}")
        with self.lock:
            try:
                self.measured_offset = self.tracking.clock_check()
            except ValueError as exc:
                raise LinkError(str(exc)) from None
            jumping = self.tracking.implausible(time.time())
        if jumping:
            raise LinkError(f"the poses on {', '.join(jumping)} jump farther than a robot can drive (more than "
                            f"{self.tracking.settings.implausible_count} times in "
                            f"{self.tracking.settings.implausible_window:g} s): two robots under one id, or a "
                            f"tracker that swapped markers?")
        reading = self.read()
        old = [f"{t} ({age:.2f} s)" for t, age in zip(self.pose_topics, reading.ages)
               if age > self.tracking.settings.stale_after]
        if old:
            raise LinkError(f"the poses on {', '.join(old)} are older by their stamps than "
                            f"{self.tracking.settings.stale_after} s: the tracker lags")

    def clock_note(self) -> str:
        """What the deployment found of the tracker's clock, for the person to check."""
        if self.measured_offset is None:
            return "the tracker's poses carry no stamps: their ages are their arrival times"
        stated = self.tracking.stated_offset
        said = f"--clock-offset {stated:g}" if stated else "synchronised clocks"
        return (f"the tracker's stamps reach us {self.measured_offset:+.3f} s after they were made ({said}; "
                f"tolerance {self.tracking.tolerance:g} s)")

    def _check_answering(self, now: float) -> None:
        from websockets.exceptions import ConnectionClosed

        pong, sent = self._ping if self._ping else (None, now)
        if pong is not None and not pong.is_set():
            if now - sent > PING_TIMEOUT:
                self.unanswered = True
                self._lose(f"the rosbridge server stopped answering (no reply to a ping for {PING_TIMEOUT} s)")
            return
        try:
            self._ping = (self.ws.ping(), now)
        except ConnectionClosed as exc:
            self._lose(f"{type(exc).__name__}: {exc}")

    def _lose(self, why: str) -> None:
        """The link is gone: said at once (the stop and the log take a moment more)."""
        if self.lost is None:
            self.lost, self.lost_at = why, time.monotonic()
            log.error("the link to the robots is lost: %s", why)

    def read(self) -> Reading:
        self._check_answering(time.monotonic())
        if self.lost:
            raise LinkLost(self.lost)
        with self.lock:
            extra = {"goals": self.goals} if self.box_topic is None else {"goal": self.box_goal}
            return self.tracking.reading(self.pose_topics, time.time(), box=self.box_topic, **extra)

    def send(self, commands: np.ndarray) -> None:
        if self.lost:
            raise LinkLost(self.lost)
        from websockets.exceptions import ConnectionClosed

        commands = np.asarray(commands, dtype=float)
        try:
            for topic, (v, w) in zip(self.cmd_topics, commands):
                self.ws.send(_twist(topic, v, w))
        except ConnectionClosed as exc:  # the reader may not have seen it yet
            self._lose(f"{type(exc).__name__}: {exc}")
            raise LinkLost(self.lost) from None
        with self.lock:
            self.tracking.commanded(self.pose_topics, commands, time.time())

    def stop_robots(self) -> bool:
        """Send zeros to every robot — over a new connection if this one was lost — and return whether the
        server confirmed it has them (it answered a ping sent after them)."""
        zeros = np.zeros((len(self.ids), 2))
        if self.unanswered:  # a frozen server neither takes a new connection nor confirms; zeros go out anyway
            try:
                self.lost, lost = None, self.lost
                self.send(zeros)
            except Exception:
                pass
            self.lost = lost
            return False
        try:
            if self.lost:
                ws = connect(self.url, timeout=1.0)
                self._connections.enter_context(ws)
                self.ws, self.lost, self.lost_at = ws, None, None
                self._advertise()
            self.send(zeros)
            return self.ws.ping().wait(PING_TIMEOUT + 0.5)
        except Exception:
            return False

    def health(self) -> dict:
        """What the reader saw: messages, poses, refusals by reason, rosbridge's status messages."""
        refused = Counter(self.refused)
        refused.update(self.tracking.refused)
        return {"messages": self.messages, "poses": self.tracking.poses, "refused": dict(refused),
                "statuses": self.statuses[-20:], "clock_offset_s": self.tracking.offset,
                "clock_offset_measured_s": self.measured_offset}

    def close(self) -> None:
        self.lost = self.lost or "closed"  # ours: the reader's end is no news
        try:
            self._connections.close()
        except Exception:
            pass
