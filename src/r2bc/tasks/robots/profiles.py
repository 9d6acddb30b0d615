"""Robot profiles and arenas: every number about the physical robots is configuration, not code.

A ``RobotProfile`` describes a differential-drive robot; an ``Arena`` the workspace and how VMAS units map to
metres. The shipped ``hero`` profile follows the public HeRo 2.0 hardware and firmware (the R2BC paper's
robots are "HeRo+", for which no public specification was found). Load another with ``load_profile(path)``
from a JSON file with the same fields.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path


@dataclass(frozen=True)
class RobotProfile:
    name: str
    footprint_radius: float
    """m: half the robot's width (it is modelled as a disc)."""
    wheel_separation: float
    """m: distance between the wheels (turns (v, w) into wheel speeds (2v -/+ L w) / 2)."""
    wheel_radius: float
    """m"""
    max_linear: float
    """m/s: the forward velocity policies and people command at most (the tasks' action bound)."""
    max_angular: float
    """rad/s: the angular velocity commanded at most (the tasks' action bound)."""
    max_linear_accel: float
    """m/s^2: the safety filter's limit on how fast the commanded forward velocity may change."""
    max_angular_accel: float
    """rad/s^2"""
    firmware_max_linear: float
    """m/s: what the robot's firmware clamps to (the safety filter never sends more)."""
    firmware_max_angular: float
    """rad/s"""
    command_timeout: float
    """s: the firmware stops the robot this long after the last command; the filter resends well within it."""
    clock_tolerance: float = 0.1
    """s: how far the tracker's clock may be from ours (or from what --clock-offset states) before a deployment
    refuses to start; and how far ahead of our clock a pose's stamp may be before it is refused."""
    stale_stops_every_robot: bool = True
    """A stale pose (old, or a frozen tracker) stops every robot (True: the others' policies see that robot
    where it no longer is) or only that robot; fresh poses resume them."""
    cmd_vel_topic: str = "/hero_{id}/velocity_controller/cmd_vel"
    """ROS topic of each robot's geometry_msgs/Twist ({id}: the robot's id)."""
    pose_topic: str = "/hero_{id}/odom"
    """ROS topic of each robot's tracked pose (nav_msgs/Odometry or geometry_msgs/PoseStamped)."""
    sources: dict = field(default_factory=dict)
    """Where each number comes from."""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not (math.isfinite(value) and value > 0):
                raise ValueError(f"robot profile {self.name!r}: {f.name} must be a positive number, got {value}")
        if self.max_linear > self.firmware_max_linear or self.max_angular > self.firmware_max_angular:
            raise ValueError(f"robot profile {self.name!r}: the commanded limits exceed the firmware's")


@dataclass(frozen=True)
class Arena:
    width: float = 1.5
    """m (x)"""
    height: float = 1.5
    """m (y)"""
    metres_per_unit: float = 0.75
    """One VMAS unit in metres: the arena [-1, 1] x [-1, 1] in VMAS units is 1.5 m x 1.5 m."""

    def __post_init__(self):
        if min(self.width, self.height, self.metres_per_unit) <= 0:
            raise ValueError("arena sizes and metres_per_unit must be positive")

    @property
    def semidim_units(self) -> tuple[float, float]:
        return self.width / 2 / self.metres_per_unit, self.height / 2 / self.metres_per_unit


HERO = RobotProfile(
    name="hero",
    footprint_radius=0.0737 / 2,
    wheel_separation=0.063,
    wheel_radius=0.0492 / 2,
    max_linear=0.15,
    max_angular=2.0,
    max_linear_accel=0.5,
    max_angular_accel=8.0,
    firmware_max_linear=0.20,
    firmware_max_angular=8.0,
    command_timeout=1.0,
    sources={
        "footprint_radius": "HeRo 2.0 hardware: footprint about 0.0737 m across",
        "wheel_separation": "HeRo 2.0 hardware: about 0.063 m",
        "wheel_radius": "HeRo 2.0 hardware: wheel diameter about 0.0492 m",
        "max_linear": "HeRo's Xbox teleoperation default in turbo (0.15 m/s; 0.07 m/s without turbo)",
        "max_angular": "HeRo's Xbox teleoperation default (2.0 rad/s)",
        "max_linear_accel": "r2bc's choice (no published figure): 0 to full speed in 0.3 s",
        "max_angular_accel": "r2bc's choice (no published figure): 0 to full turn rate in 0.25 s",
        "firmware_max_linear": "HeRo firmware constant MAX_LINEAR_VEL 0.20 m/s",
        "firmware_max_angular": "HeRo firmware constant MAX_ANGULAR_VEL 8.0 rad/s",
        "command_timeout": "HeRo firmware: the motors stop 1 s after the last command",
        "clock_tolerance": "r2bc's choice: chrony keeps LAN clocks within milliseconds; a pose 0.1 s old moves a "
                           "robot at most 2 cm",
        "stale_stops_every_robot": "r2bc's choice: a robot driving blind endangers the others",
        "cmd_vel_topic": "HeRo ROS topics: /hero_<id>/velocity_controller/cmd_vel (geometry_msgs/Twist)",
        "pose_topic": "HeRo ROS topics: /hero_<id>/odom (overhead tracking publishes nav_msgs/Odometry)",
    },
)

PROFILES = {HERO.name: HERO}
ARENA = Arena()


def load_profile(spec: str) -> RobotProfile:
    """A shipped profile by name (``hero``) or a JSON file with RobotProfile's fields."""
    if spec in PROFILES:
        return PROFILES[spec]
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"unknown robot profile {spec!r}: give one of {', '.join(PROFILES)} or a JSON file")
    data = json.loads(path.read_text())
    known = {f.name for f in fields(RobotProfile)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{path}: unknown profile fields {sorted(unknown)}")
    return RobotProfile(**data)
