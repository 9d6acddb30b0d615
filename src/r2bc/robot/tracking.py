"""Tracked poses -> what a deployment may trust: one estimator for every link.

A tracker (an overhead camera, a motion-capture system, the simulated arena) reports poses stamped on its own
clock; they reach us late, sometimes in bunches, sometimes twice the same. ``Tracking`` keeps one ``Body`` per
tracked thing (each robot, the box) and turns what arrived into a ``Reading`` (r2bc.tasks.robots.observe):

- **Age from the tracker's clock, the clocks judged, not assumed.** A pose is as old as its stamp says: its
  stamp moved onto our clock by the offset between the clocks (our clock minus the tracker's), plus the time
  since. The offset is *stated* — 0 for synchronised clocks (chrony or NTP, as ROS deployments run), or what
  ``--clock-offset`` says — and checked against what is measured: ``clock_check`` takes the smallest
  arrival-minus-stamp of the first second (network delay only ever adds) and refuses a start where it differs
  from the stated offset by more than the profile's ``clock_tolerance``. A lag there from the first pose and a
  tracker clock that runs behind look the same from here, and driving is the unsafe guess, so both refuse.
  During the run the offset can only move down (a stamp ahead of our clock proves it too high: lower ages are
  never believed), by at most the tolerance in all, and a pose stamped ahead of our clock by more than the
  tolerance is refused and counted, never taken as age 0. So a lag that starts mid-run is always a lag. A pose
  without a stamp is as old as its arrival.
- **A frozen tracker.** A pose that does not change for ``frozen_after`` seconds while its robot was commanded
  to move is stale however new its stamps (a tracker that re-sends its last pose). It stays stale until the pose
  changes. A real tracker's noise changes every pose, so "does not change" means by less than 1 micrometre.
- **Poses that must be physically possible.** A pose that implies, since the body's last accepted pose, more
  than ``implausible_factor`` times the firmware's speed or turn rate (plus the tracker's noise,
  ``position_slack`` and ``heading_slack``) is refused and counted. ``implausible_count`` such refusals within
  ``implausible_window`` seconds make the body *implausible* (stale: two robots under one id, or a tracker that
  swapped its markers) until a window passes without one; the next pose is then taken as its new anchor, so a
  robot carried by hand is found again.
- **Velocity from poses**, never from arrival times: the difference between the newest pose and the newest one
  at least ``min_span`` older on the tracker's clock (so two poses of a bunch 2 ms apart never divide by 2 ms),
  low-pass filtered with time constant ``smoothing``, and bounded by what the robot can physically do (its
  firmware's speed limit).
- **Other implausible poses are refused** too (not finite, farther than ``max_distance`` from the origin, or
  older than the body's newest), counted by reason, and change nothing.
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
    frozen_after: float = 0.3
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
    implausible_factor: float = 2.0
    """A pose implying more than this multiple of the firmware's speed or turn rate is refused."""
    position_slack: float = 0.02
    """m: the tracker's noise, allowed on top of what the robot can drive between two poses."""
    heading_slack: float = 0.3
    """rad: the same for headings."""
    implausible_count: int = 3
    """Refused jumps within ``implausible_window`` that make a body implausible (stale)."""
    implausible_window: float = 1.0
    """s"""
    clock_window: float = 1.0
    """s: how long the clocks' offset is measured at start (r2bc.robot.rosbridge.RosbridgeLink.wait_for_poses)."""


@dataclass
class Body:
    """One tracked thing: its newest pose, its filtered velocity, and when it last changed."""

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
    jumps: deque = field(default_factory=lambda: deque(maxlen=64))
    """our clock at each refused jump (a pose the robot could not have driven to)"""
    anchor: bool = False
    """the next pose is taken as is (after a run of jumps: the robot may have been carried)"""
    heard: bool = False
    """any pose arrived, accepted or not"""


UNCHANGED = 1e-6


class ClockError(ValueError):
    """The tracker's stamps and our clock disagree beyond the tolerance: a one-line reason with both remedies."""


class Tracking:
    """Every body's newest pose and velocity, their ages, whether the tracker froze and whether a pose is
    physically possible (module docstring). ``profile``: the robots' (r2bc.tasks.robots.profiles): their
    firmware's limits and the clocks' tolerance; ``clock_offset``: our clock minus the tracker's, as stated
    (0: synchronised clocks)."""

    def __init__(self, names: list[str], profile, settings: TrackingSettings = TrackingSettings(),
                 clock_offset: float = 0.0):
        self.settings = settings
        self.bodies = {name: Body() for name in names}
        self.names = list(names)
        self.max_speed, self.max_turn = profile.firmware_max_linear, profile.firmware_max_angular
        self.tolerance = profile.clock_tolerance
        self.stated_offset = float(clock_offset)
        self.offset = float(clock_offset)
        self.refused: Counter = Counter()
        self.poses = 0
        self.clock_samples: list[tuple[float, float]] = []
        """(arrival, arrival - stamp) of the first ``clock_window`` seconds of stamped poses"""

    def pose(self, name: str, pos, rot: float, stamp: Optional[float], arrival: float) -> Optional[str]:
        """A pose of ``name`` at ``pos`` (m) and heading ``rot``, stamped ``stamp`` on the tracker's clock (None:
        no stamp), arriving at ``arrival`` on ours. Returns why it was refused, or None."""
        body = self.bodies[name]
        why = self._check(pos, rot, stamp)
        if why is None:
            body.heard = True
            when = arrival if stamp is None else self._on_our_clock(stamp, arrival)
            pos, rot = np.asarray(pos, dtype=np.float64).reshape(2), float(rot)
            if when is None:
                why = f"stamped more than {self.tolerance:g} s ahead of our clock"
            elif when <= body.stamp:
                why = "older than the newest pose"
            elif self._impossible(body, pos, rot, when):
                why = "a jump the robot cannot drive"
                body.jumps.append(arrival)
                recent = [t for t in body.jumps if arrival - t <= self.settings.implausible_window]
                body.anchor = len(recent) >= self.settings.implausible_count
            else:
                self._update(body, pos, rot, when, arrival)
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

    def _on_our_clock(self, stamp: float, arrival: float) -> Optional[float]:
        """The stamp on our clock, or None for a stamp ahead of our clock by more than the tolerance."""
        seen = arrival - stamp  # the offset plus the network's delay: never below the offset
        if not self.clock_samples or arrival - self.clock_samples[0][0] <= self.settings.clock_window:
            self.clock_samples.append((arrival, seen))
        if seen < self.offset - self.tolerance:
            return None
        # a stamp ahead of our clock proves the offset smaller: follow it down, never beyond the tolerance
        self.offset = max(min(self.offset, seen), self.stated_offset - self.tolerance)
        return stamp + self.offset

    def clock_check(self) -> Optional[float]:
        """The measured offset (the smallest arrival - stamp of the first second; None without stamps), or a
        ClockError where it differs from the stated one by more than the tolerance."""
        if not self.clock_samples:
            return None
        measured = min(seen for _, seen in self.clock_samples)
        gap = measured - self.stated_offset
        if abs(gap) <= self.tolerance:
            return measured
        stated = (f"--clock-offset {self.stated_offset:g} says {self.stated_offset:+.3f} s" if self.stated_offset
                  else "the clocks are taken to be synchronised")
        late = (f"the tracker's stamps are {abs(measured):.3f} s {'behind' if measured > 0 else 'ahead of'} this "
                f"machine's clock ({stated}; tolerance {self.tolerance:g} s)")
        raise ClockError(f"{late}: either the poses arrive late or the clocks disagree, and driving on either is "
                         f"unsafe. Synchronise the clocks (chrony or NTP on both machines), or, if the tracker's "
                         f"clock really is off by a known amount, state it with --clock-offset {measured:.3f}")

    def _impossible(self, body: Body, pos: np.ndarray, rot: float, when: float) -> bool:
        """Whether the robot cannot have driven from its last accepted pose to this one in the time between."""
        if body.pos is None or body.anchor:
            return False
        s, dt = self.settings, when - body.stamp
        far = np.hypot(*(pos - body.pos)) > s.implausible_factor * self.max_speed * dt + s.position_slack
        turned = abs(math.remainder(rot - body.rot, 2 * math.pi)) > s.implausible_factor * self.max_turn * dt \
            + s.heading_slack
        return bool(far or turned)

    def _update(self, body: Body, pos: np.ndarray, rot: float, when: float, arrival: float) -> None:
        s = self.settings
        if body.anchor:  # a new anchor after a run of jumps: nothing before it is this robot's motion
            body.history.clear()
            body.vel, body.anchor = np.zeros(2), False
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
                body.vel = vel * (self.max_speed / speed) if speed > self.max_speed else vel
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

    def _implausible(self, body: Body, now: float) -> bool:
        """A run of jumps in the last window: two robots on one id, or a tracker that swapped markers."""
        s = self.settings
        return sum(1 for t in body.jumps if now - t <= s.implausible_window) >= s.implausible_count

    def age(self, name: str, now: float) -> float:
        body = self.bodies[name]
        return max(0.0, now - body.stamp) if body.pos is not None else math.inf

    def reading(self, robots: list[str], now: float, box: Optional[str] = None, **extra) -> Reading:
        """The robots' (and the box's) newest poses as a Reading at ``now`` on our clock: ``ages`` by the stamps,
        ``frozen`` for robots whose tracker froze, ``implausible`` for robots whose poses jump. A robot never
        seen has age inf."""
        bodies = [self.bodies[n] for n in robots]
        reading = Reading(pos=np.array([b.pos if b.pos is not None else np.zeros(2) for b in bodies]),
                          rot=np.array([b.rot for b in bodies]), vel=np.array([b.vel for b in bodies]),
                          ages=np.array([self.age(n, now) for n in robots]),
                          frozen=np.array([self._frozen(b, now) for b in bodies]),
                          implausible=np.array([self._implausible(b, now) for b in bodies]), **extra)
        if box is not None:
            b = self.bodies[box]
            reading.box_pos = b.pos if b.pos is not None else np.zeros(2)
            reading.box_rot, reading.box_vel = b.rot, b.vel.copy()
            reading.ages = np.maximum(reading.ages, self.age(box, now))  # every robot's observation holds the box
            reading.implausible = reading.implausible | self._implausible(b, now)
        return reading

    def missing(self) -> list[str]:
        """The bodies never heard from."""
        return [n for n in self.names if not self.bodies[n].heard]

    def implausible(self, now: float) -> list[str]:
        return [n for n in self.names if self._implausible(self.bodies[n], now)]
