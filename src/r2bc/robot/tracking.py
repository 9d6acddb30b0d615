"""Tracked poses -> what a deployment may trust: one estimator for every link.

A tracker (an overhead camera, a motion-capture system, the simulated arena) reports poses stamped on its own
clock; they reach us late, sometimes in bunches, sometimes twice the same. ``Tracking`` keeps one ``Body`` per
tracked thing (each robot, the box) and turns what arrived into a ``Reading`` (r2bc.tasks.robots.observe):

- **Age from the tracker's clock.** A pose is as old as its stamp says: its stamp moved onto our clock with the
  offset between the clocks (estimated as the smallest arrival-minus-stamp seen, since network delay only ever
  adds; or given, when the clocks are synchronised), plus the time since. A pose without a stamp is as old as
  its arrival. A tracker that starts lagging is therefore seen at once — a lag present from the very first pose
  cannot be told from a clock offset, unless the offset is given (``clock_offset=0`` for synchronised clocks).
- **A frozen tracker.** A pose that does not change for ``frozen_after`` seconds while its robot was commanded
  to move is stale however new its stamps (a tracker that re-sends its last pose). It stays stale until the pose
  changes. A real tracker's noise changes every pose, so "does not change" means by less than 1 micrometre.
- **Velocity from poses**, never from arrival times: the difference between the newest pose and the newest one
  at least ``min_span`` older on the tracker's clock (so two poses of a bunch 2 ms apart never divide by 2 ms),
  low-pass filtered with time constant ``smoothing``, and bounded by what the robot can physically do (its
  firmware's speed limit).
- **Implausible poses are refused** (not finite, farther than ``max_distance`` from the origin, or older than the
  body's newest), counted by reason, and change nothing.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from r2bc.tasks.robots.observe import Reading


@dataclass(frozen=True)
class TrackingSettings:
    stale_after: float = 0.5
    """s: a pose older than this (by its stamp) is stale; the safety filter stops the robots."""
    frozen_after: float = 0.5
    """s: a pose unchanged this long while its robot was commanded to move is stale (a frozen tracker)."""
    min_span: float = 0.05
    """s of tracker time a velocity is differenced over at least (bunched poses)."""
    smoothing: float = 0.1
    """s: the low-pass filter's time constant."""
    max_distance: float = 1000.0
    """m: a pose farther than this from the origin is refused as implausible."""
    moving_linear: float = 0.02
    """m/s: a command at least this fast (or ``moving_angular``) means the robot should move."""
    moving_angular: float = 0.2
    """rad/s"""


@dataclass
class Body:
    """One tracked thing: its newest pose, its filtered velocity, and when it last changed."""

    max_speed: float
    pos: Optional[np.ndarray] = None
    rot: float = 0.0
    stamp: float = -math.inf
    """the newest pose's time on our clock (its stamp plus the clock offset, or its arrival)"""
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    history: deque = field(default_factory=lambda: deque(maxlen=32))
    """(stamp, pos) of recent poses, for differencing over at least min_span"""
    changed_at: float = -math.inf
    """our clock when the pose last changed"""
    moving_since: Optional[float] = None
    """our clock since when the robot has been commanded to move without a break"""
    frozen: bool = False


UNCHANGED = 1e-6


class Tracking:
    """Every body's newest pose and velocity, their ages and whether the tracker froze (module docstring)."""

    def __init__(self, names: list[str], max_speed: float, settings: TrackingSettings = TrackingSettings(),
                 clock_offset: Optional[float] = None):
        self.settings = settings
        self.bodies = {name: Body(max_speed) for name in names}
        self.names = list(names)
        self.known_offset = clock_offset
        self.offset: Optional[float] = clock_offset
        self.refused: Counter = Counter()
        self.poses = 0

    def pose(self, name: str, pos, rot: float, stamp: Optional[float], arrival: float) -> Optional[str]:
        """A pose of ``name`` at ``pos`` (m) and heading ``rot``, stamped ``stamp`` on the tracker's clock (None:
        no stamp), arriving at ``arrival`` on ours. Returns why it was refused, or None."""
        why = self._check(pos, rot, stamp)
        if why is None:
            when = arrival if stamp is None else stamp + self._offset(stamp, arrival)
            body = self.bodies[name]
            if when <= body.stamp:
                why = "older than the newest pose"
            else:
                self._update(body, np.asarray(pos, dtype=np.float64), float(rot), when, arrival)
        if why is not None:
            self.refused[why] += 1
        return why

    def _check(self, pos, rot, stamp) -> Optional[str]:
        try:
            pos = np.asarray(pos, dtype=np.float64).reshape(2)
            rot = float(rot)
        except (TypeError, ValueError):
            return "not a position and a heading"
        if not (np.isfinite(pos).all() and math.isfinite(rot)):
            return "not finite"
        if np.hypot(*pos) > self.settings.max_distance:
            return f"farther than {self.settings.max_distance:g} m"
        if stamp is not None and not math.isfinite(stamp):
            return "stamp not finite"
        return None

    def _offset(self, stamp: float, arrival: float) -> float:
        if self.known_offset is None:  # delay only adds: the smallest arrival - stamp is the clocks' offset
            self.offset = arrival - stamp if self.offset is None else min(self.offset, arrival - stamp)
        return self.offset

    def _update(self, body: Body, pos: np.ndarray, rot: float, when: float, arrival: float) -> None:
        s = self.settings
        if body.pos is not None:
            rot_change = abs(math.remainder(rot - body.rot, 2 * math.pi))
            if np.abs(pos - body.pos).max() > UNCHANGED or rot_change > UNCHANGED:
                body.changed_at, body.frozen = arrival, False
            reference = next(((t, p) for t, p in reversed(body.history) if when - t >= s.min_span), None)
            if reference is not None:
                t, p = reference
                raw = (pos - p) / (when - t)
                alpha = 1.0 - math.exp(-(when - body.stamp) / s.smoothing)
                vel = body.vel + alpha * (raw - body.vel)
                speed = float(np.hypot(*vel))
                body.vel = vel * (body.max_speed / speed) if speed > body.max_speed else vel
        else:
            body.changed_at = arrival
        body.pos, body.rot, body.stamp = pos, rot, when
        body.history.append((when, pos))
        self.poses += 1

    def commanded(self, names: list[str], commands: np.ndarray, now: float) -> None:
        """The commands (m/s, rad/s) just sent to the robots ``names``: a robot told to move whose pose then
        does not change is seen by a frozen tracker."""
        s = self.settings
        for name, (v, w) in zip(names, np.asarray(commands, dtype=np.float64)):
            body = self.bodies[name]
            moving = abs(v) >= s.moving_linear or abs(w) >= s.moving_angular
            if not moving:
                body.moving_since = None
            elif body.moving_since is None:
                body.moving_since = now

    def _frozen(self, body: Body, now: float) -> bool:
        if body.pos is not None and body.moving_since is not None and \
                now - max(body.changed_at, body.moving_since) >= self.settings.frozen_after:
            body.frozen = True  # until the pose changes: stopping the robot must not make it look fine again
        return body.frozen

    def age(self, name: str, now: float) -> float:
        body = self.bodies[name]
        return max(0.0, now - body.stamp) if body.pos is not None else math.inf

    def reading(self, robots: list[str], now: float, box: Optional[str] = None, **extra) -> Reading:
        """The robots' (and the box's) newest poses as a Reading at ``now`` on our clock: ``ages`` by the stamps,
        ``frozen`` for robots whose tracker froze. A robot never seen has age inf."""
        bodies = [self.bodies[n] for n in robots]
        reading = Reading(pos=np.array([b.pos if b.pos is not None else np.zeros(2) for b in bodies]),
                          rot=np.array([b.rot for b in bodies]), vel=np.array([b.vel for b in bodies]),
                          ages=np.array([self.age(n, now) for n in robots]),
                          frozen=np.array([self._frozen(b, now) for b in bodies]), **extra)
        if box is not None:
            b = self.bodies[box]
            reading.box_pos = b.pos if b.pos is not None else np.zeros(2)
            reading.box_rot, reading.box_vel = b.rot, b.vel.copy()
            reading.ages = np.maximum(reading.ages, self.age(box, now))  # every robot's observation holds the box
        return reading

    def missing(self) -> list[str]:
        """The bodies never seen."""
        return [n for n in self.names if self.bodies[n].pos is None]
