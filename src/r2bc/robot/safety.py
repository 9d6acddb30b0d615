"""The safety filter between policies and robots.

Every command a robot receives passes through ``SafetyFilter.filter``: non-finite values become zero, (v, w)
are clipped to the profile's limits (and never beyond its firmware's), changes are limited to the profile's
accelerations, and a robot whose pose is stale — older than ``stale_after`` by its stamp, never seen, from a
tracker that froze, or jumping farther than the robot can drive (r2bc.robot.tracking) — is stopped at once, and with it every robot where the profile says
so (a policy acting on an old pose drives blind, and the others' observations hold that robot where it no
longer is). Fresh poses resume them. The deployment loop resends at the control rate (HeRo's firmware stops a
robot 1 s after its last command) and sends ``stop()`` however the run ends.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from r2bc.tasks.robots.profiles import RobotProfile


class SafetyFilter:
    def __init__(self, profile: RobotProfile, n_robots: int, period: float, stale_after: float = 0.5):
        self.profile, self.n, self.period, self.stale_after = profile, n_robots, period, stale_after
        self.limit = np.array([min(profile.max_linear, profile.firmware_max_linear),
                               min(profile.max_angular, profile.firmware_max_angular)], dtype=np.float64)
        self.step = np.array([profile.max_linear_accel, profile.max_angular_accel]) * period
        self.last = np.zeros((n_robots, 2))
        self.reasons: list[str] = []
        self.stopped_ticks = 0
        """ticks on which a stale pose stopped a robot"""

    def stale(self, pose_ages: np.ndarray, frozen: Optional[np.ndarray] = None,
              implausible: Optional[np.ndarray] = None) -> np.ndarray:
        """[N] bool: robots whose pose may not be trusted; records why in ``reasons``."""
        ages = np.asarray(pose_ages, dtype=np.float64)
        flags = lambda a: np.zeros(self.n, dtype=bool) if a is None else np.asarray(a, dtype=bool)
        frozen, implausible = flags(frozen), flags(implausible)
        old = ~(np.isfinite(ages) & (ages <= self.stale_after))
        for i in np.flatnonzero(old):
            self.reasons.append(f"robot {i}: no pose yet" if not np.isfinite(ages[i]) else
                                f"robot {i}: pose {ages[i]:.2f} s old (stale after {self.stale_after} s)")
        for i in np.flatnonzero(frozen & ~old):
            self.reasons.append(f"robot {i}: the tracker froze (its pose has not changed while it was commanded "
                                f"to move)")
        for i in np.flatnonzero(implausible & ~old & ~frozen):
            self.reasons.append(f"robot {i}: its poses jump farther than it can drive (two robots under one id, "
                                f"or a tracker that swapped markers?)")
        return old | frozen | implausible

    def filter(self, commands: np.ndarray, pose_ages: np.ndarray, frozen: Optional[np.ndarray] = None,
               implausible: Optional[np.ndarray] = None) -> np.ndarray:
        """commands [N, 2] (m/s, rad/s), pose_ages [N] s (how old each robot's pose is), frozen [N],
        implausible [N] -> [N, 2]."""
        self.reasons = []
        cmd = np.array(commands, dtype=np.float64).reshape(self.n, 2)
        if not np.isfinite(cmd).all():
            self.reasons.append("non-finite command set to zero")
            cmd = np.where(np.isfinite(cmd), cmd, 0.0)
        stale = self.stale(pose_ages, frozen, implausible)
        if stale.any():
            self.stopped_ticks += 1
            if self.profile.stale_stops_every_robot:
                self.reasons.append("every robot stopped")
                return self.stop()
            self.reasons.append("those robots stopped")
        clipped = np.clip(cmd, -self.limit, self.limit)
        if (clipped != cmd).any():
            self.reasons.append("clipped to the profile's limits")
        limited = np.clip(clipped, self.last - self.step, self.last + self.step)
        if (limited != clipped).any():
            self.reasons.append("acceleration limited")
        limited[stale] = 0.0  # at once, not ramped down: the robot drives blind
        self.last = limited
        return limited.copy()

    def stop(self) -> np.ndarray:
        self.last = np.zeros((self.n, 2))
        return self.last.copy()
