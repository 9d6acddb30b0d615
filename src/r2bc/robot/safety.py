"""The safety filter between policies and robots.

Every command a robot receives passes through ``SafetyFilter.filter``: non-finite values become zero, (v, w)
are clipped to the profile's limits (and never beyond its firmware's), changes are limited to the profile's
accelerations, and when any robot's pose is stale every robot is stopped (a policy acting on an old pose drives
blind). The deployment loop resends at the control rate (HeRo's firmware stops a robot 1 s after its last
command) and sends ``stop()`` on exit, on an exception, on a dropped link and on Ctrl-C.
"""

from __future__ import annotations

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

    def filter(self, commands: np.ndarray, pose_ages: np.ndarray) -> np.ndarray:
        """commands [N, 2] (m/s, rad/s), pose_ages [N] seconds since each robot's pose was seen -> [N, 2]."""
        self.reasons = []
        cmd = np.array(commands, dtype=np.float64).reshape(self.n, 2)
        ages = np.asarray(pose_ages, dtype=np.float64)
        if not np.isfinite(cmd).all():
            self.reasons.append("non-finite command set to zero")
            cmd = np.where(np.isfinite(cmd), cmd, 0.0)
        if not (np.isfinite(ages).all() and (ages <= self.stale_after).all()):
            self.reasons.append(f"pose older than {self.stale_after} s: every robot stopped")
            return self.stop()
        clipped = np.clip(cmd, -self.limit, self.limit)
        if (clipped != cmd).any():
            self.reasons.append("clipped to the profile's limits")
        limited = np.clip(clipped, self.last - self.step, self.last + self.step)
        if (limited != clipped).any():
            self.reasons.append("acceleration limited")
        self.last = limited
        return limited

    def stop(self) -> np.ndarray:
        self.last = np.zeros((self.n, 2))
        return self.last.copy()
