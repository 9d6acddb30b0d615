"""Links: where deployment reads poses and sends velocity commands.

Both speak metres, seconds and radians (the deployment converts to and from VMAS units at its edge):
``read()`` -> a ``Reading`` (r2bc.tasks.robots.observe: every robot's pose and velocity, the box, the goals,
and how old each robot's pose is), ``send(commands [N, 2])`` with (v m/s, w rad/s) per robot, ``close()``.

- ``SimLink``: VMAS stands in for the arena (the robot task's own scenario, one episode from a seed), with
  sim-to-real perturbations: actuation noise and lag, tracking noise and dropped frames, another drag for the
  box. ``advance()`` moves the simulated arena one control period.
- ``RosbridgeLink``: the rosbridge v2 protocol (JSON over a websocket; reaches ROS 1 and ROS 2): advertises and
  publishes a geometry_msgs/Twist per robot, subscribes to each robot's pose (nav_msgs/Odometry or
  geometry_msgs/PoseStamped) with a throttle and a queue of one, and keeps only the newest pose (rosbridge
  queues otherwise grow to seconds of backlog). Velocities are differenced from successive poses, since an
  overhead tracker's Odometry often carries none.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch

from r2bc.tasks import make_env, reset_episodes
from r2bc.tasks.robots.observe import Reading
from r2bc.tasks.robots.profiles import ARENA


@dataclass(frozen=True)
class Perturbations:
    actuation_noise: float = 0.0
    """Relative standard deviation of each executed velocity (0.1: 10% noise)."""
    actuation_lag: int = 0
    """Control periods between a command and its effect."""
    tracking_noise: float = 0.0
    """Standard deviation of tracked positions (m); headings get the same in radians per 0.1 m."""
    dropped_frames: float = 0.0
    """Probability that a robot's pose is not updated in a period (its age grows)."""
    box_drag: Optional[float] = None
    """The box's drag (VMAS's default 0.25): friction with another floor."""
    seed: int = 0

    @property
    def any(self) -> bool:
        return bool(self.actuation_noise or self.actuation_lag or self.tracking_noise or self.dropped_frames
                    or self.box_drag is not None)


class LinkLost(RuntimeError):
    """The link to the robots went away."""


class SimLink:
    """A VMAS arena behind the link (module docstring). ``returns`` accumulates the task's team reward."""

    def __init__(self, task, seed: int, perturbations: Perturbations = Perturbations(), arena=None):
        self.task, self.perturb, self.arena = task, perturbations, arena or ARENA
        self.env = make_env(task, 1)
        reset_episodes(self.env, [seed])
        self.scenario = self.env.scenario
        if perturbations.box_drag is not None and hasattr(self.scenario, "packages"):
            self.scenario.packages[0]._drag = perturbations.box_drag
        self.rng = np.random.default_rng(perturbations.seed)
        N = task.n_agents
        self.pending = [np.zeros((N, 2))] * perturbations.actuation_lag
        self.command = np.zeros((N, 2))
        self.t = 0.0
        self.seen = np.zeros(N)
        self.sent: list[np.ndarray] = []
        self.returns = 0.0
        self.done = False
        self._last = self._observe(force=True)

    def _observe(self, force: bool = False) -> Reading:
        state = {k: v.numpy()[0].astype(np.float64) for k, v in self.scenario.world_state().items()}
        mpu, p = self.arena.metres_per_unit, self.perturb
        N = self.task.n_agents
        pos, rot, vel = state["pos"] * mpu, state["rot"].copy(), state["vel"] * mpu
        if p.tracking_noise:
            pos = pos + self.rng.normal(0, p.tracking_noise, pos.shape)
            rot = rot + self.rng.normal(0, p.tracking_noise * 10, rot.shape)
        fresh = np.ones(N, dtype=bool) if force else self.rng.random(N) >= p.dropped_frames
        if not force:
            last = self._last
            pos = np.where(fresh[:, None], pos, last.pos)
            rot = np.where(fresh, rot, last.rot)
            vel = np.where(fresh[:, None], vel, last.vel)
        self.seen = np.where(fresh, self.t, self.seen)
        reading = Reading(pos=pos, rot=rot, vel=vel, ages=self.t - self.seen)
        if "goal" in state and state["goal"].ndim == 2:
            reading.goals = state["goal"] * mpu
        if "box_pos" in state:
            reading.box_pos, reading.box_rot = state["box_pos"] * mpu, float(state["box_rot"])
            reading.box_vel, reading.goal = state["box_vel"] * mpu, state["goal"] * mpu
        return reading

    def read(self) -> Reading:
        return self._last

    def send(self, commands: np.ndarray) -> None:
        self.command = np.array(commands, dtype=np.float64)
        self.sent.append(self.command.copy())

    def advance(self) -> None:
        """One control period of the simulated arena under the commands sent (lagged, noisy)."""
        self.pending.append(self.command)
        executed = self.pending.pop(0)
        if self.perturb.actuation_noise:
            executed = executed * (1 + self.rng.normal(0, self.perturb.actuation_noise, executed.shape))
        units = executed.copy()
        units[:, 0] /= self.arena.metres_per_unit
        action = self.task.clamp(torch.tensor(units, dtype=torch.float32))
        _, rews, dones, _ = self.env.step([action[i : i + 1] for i in range(self.task.n_agents)])
        if not self.done:
            self.returns += float(torch.stack(rews).mean())
        self.done = self.done or bool(dones[0])
        self.t += self.task.dt
        self._last = self._observe()

    def close(self) -> None:
        pass


def _yaw(q: dict) -> float:
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class _Track:
    pos: Optional[np.ndarray] = None
    rot: float = 0.0
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    stamp: float = -math.inf


class RosbridgeLink:
    """rosbridge v2 client (module docstring). ``robot_ids``: the ids in the profile's topic templates."""

    def __init__(self, url: str, robot_ids: list, profile, goals: Optional[np.ndarray] = None,
                 box_topic: Optional[str] = None, box_goal: Optional[np.ndarray] = None, throttle_ms: int = 50,
                 pose_type: str = "nav_msgs/Odometry", connect_timeout: float = 5.0):
        from contextlib import ExitStack

        from websockets.sync.client import connect

        self.url, self.ids, self.profile = url, list(robot_ids), profile
        self._connections = ExitStack()
        self.cmd_topics = [profile.cmd_vel_topic.format(id=i) for i in self.ids]
        self.pose_topics = [profile.pose_topic.format(id=i) for i in self.ids]
        self.box_topic, self.goals, self.box_goal = box_topic, goals, box_goal
        self.tracks = {t: _Track() for t in self.pose_topics + ([box_topic] if box_topic else [])}
        self.lock = threading.Lock()
        self.lost: Optional[str] = None
        self._connect = lambda: self._connections.enter_context(
            connect(url, open_timeout=connect_timeout, max_size=2**20))
        self.ws = self._connect()
        self._setup(throttle_ms, pose_type)
        self.reader = threading.Thread(target=self._read_loop, daemon=True)
        self.reader.start()

    def _setup(self, throttle_ms: int, pose_type: str) -> None:
        for topic in self.cmd_topics:
            self.ws.send(json.dumps({"op": "advertise", "topic": topic, "type": "geometry_msgs/Twist"}))
        for topic in self.tracks:
            # newest only: a queue of one, throttled to about the control rate
            self.ws.send(json.dumps({"op": "subscribe", "topic": topic, "type": pose_type,
                                     "throttle_rate": throttle_ms, "queue_length": 1}))

    def _read_loop(self) -> None:
        try:
            for text in self.ws:
                try:
                    msg = json.loads(text)
                except json.JSONDecodeError:
                    continue  # a bad message from the server changes nothing
                if msg.get("op") != "publish" or msg.get("topic") not in self.tracks:
                    continue
                self._on_pose(msg["topic"], msg.get("msg", {}))
        except Exception as exc:  # the connection closed or broke
            self.lost = f"{type(exc).__name__}: {exc}"
        else:
            self.lost = "the rosbridge server closed the connection"

    def _on_pose(self, topic: str, msg: dict) -> None:
        pose = msg.get("pose", {})
        pose = pose.get("pose", pose)  # Odometry nests pose.pose; PoseStamped has pose
        try:
            p = pose["position"]
            pos = np.array([float(p["x"]), float(p["y"])])
            rot = _yaw(pose.get("orientation", {}))
        except (KeyError, TypeError, ValueError):
            return
        if not (np.isfinite(pos).all() and math.isfinite(rot)):
            return
        now = time.monotonic()
        with self.lock:
            track = self.tracks[topic]
            if track.pos is not None and now > track.stamp:
                track.vel = (pos - track.pos) / (now - track.stamp)
            track.pos, track.rot, track.stamp = pos, rot, now

    def read(self) -> Reading:
        if self.lost:
            raise LinkLost(self.lost)
        now = time.monotonic()
        with self.lock:
            robots = [self.tracks[t] for t in self.pose_topics]
            missing = [t for t, tr in zip(self.pose_topics, robots) if tr.pos is None]
            pos = np.array([tr.pos if tr.pos is not None else np.zeros(2) for tr in robots])
            reading = Reading(pos=pos, rot=np.array([tr.rot for tr in robots]),
                              vel=np.array([tr.vel for tr in robots]),
                              ages=np.array([now - tr.stamp for tr in robots]), goals=self.goals)
            if self.box_topic:
                box = self.tracks[self.box_topic]
                if box.pos is None:
                    missing.append(self.box_topic)
                    reading.ages[:] = math.inf
                reading.box_pos = box.pos if box.pos is not None else np.zeros(2)
                reading.box_rot, reading.box_vel, reading.goal = box.rot, box.vel, self.box_goal
        if missing:
            reading.ages[:] = np.where(np.isfinite(reading.ages), reading.ages, math.inf)
        return reading

    def send(self, commands: np.ndarray) -> None:
        if self.lost:
            raise LinkLost(self.lost)
        for topic, (v, w) in zip(self.cmd_topics, np.asarray(commands, dtype=float)):
            self.ws.send(json.dumps({"op": "publish", "topic": topic,
                                     "msg": {"linear": {"x": float(v), "y": 0.0, "z": 0.0},
                                             "angular": {"x": 0.0, "y": 0.0, "z": float(w)}}}))

    def stop_robots(self) -> bool:
        """Send zeros to every robot, reconnecting once if the link was lost; True if they went out."""
        zeros = np.zeros((len(self.ids), 2))
        try:
            if self.lost:
                self.ws = self._connect()
                self.lost = None
                for topic in self.cmd_topics:
                    self.ws.send(json.dumps({"op": "advertise", "topic": topic, "type": "geometry_msgs/Twist"}))
            self.send(zeros)
            return True
        except Exception:
            return False  # HeRo's firmware stops a robot 1 s after its last command anyway

    def close(self) -> None:
        try:
            self._connections.close()
        except Exception:
            pass
