"""One observation builder for the simulator and the real world.

A robot's policy must see the same observation from a tracked pose as from the simulator, so the robot tasks'
scenarios compute their observations by calling these functions on the world's state, and the deployment loop
calls them on the poses a link reports. Everything is in VMAS units (the deployment divides metres by the
arena's ``metres_per_unit`` first). Shapes: B worlds, N robots.

Navigation (``navigation_observation``), per robot, 8 + n_rays values:
    pos (2), vel (2), cos and sin of heading (2), the goal in the robot's own frame (2: ahead, to the left),
    a mock LiDAR (n_rays: range minus the distance to the nearest other robot along each ray, 0 for no hit;
    rays start at the heading and go counter-clockwise), computed from the other robots' poses as the paper's
    overhead camera did ("mock LiDAR values are computed instantaneously using the centralized video feed").
Block pushing (``pushing_observation``), per robot, 14 values:
    pos (2), vel (2), cos and sin of heading (2), the box in the robot's frame (2), cos and sin of the box's
    heading relative to the robot's (2), the goal relative to the box (2, world frame), the box's velocity (2).

The real world arrives as a ``Reading`` (what a link reports, in metres); ``Observer`` turns one into every
robot's observation with the task's own scenario's builder — the very function its simulator called in
training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch


@dataclass
class Reading:
    """What a link (r2bc.robot.links) reports of the world, in metres, seconds and radians."""

    pos: np.ndarray
    """[N, 2] m"""
    rot: np.ndarray
    """[N] rad"""
    vel: np.ndarray
    """[N, 2] m/s, world frame"""
    ages: np.ndarray
    """[N] seconds: how old each robot's newest pose is (by its stamp, where the tracker stamps)"""
    frozen: Optional[np.ndarray] = None
    """[N] bool: the robot's pose has not changed while it was commanded to move (a frozen tracker)"""
    implausible: Optional[np.ndarray] = None
    """[N] bool: the robot's poses jump farther than it can drive (two robots under one id, a marker swap)"""
    goals: Optional[np.ndarray] = None
    """[N, 2] m (navigation)"""
    box_pos: Optional[np.ndarray] = None
    box_rot: Optional[float] = None
    box_vel: Optional[np.ndarray] = None
    goal: Optional[np.ndarray] = None
    """[2] m: the box's goal (block pushing)"""


def reading_to_units(reading: Reading, metres_per_unit: float) -> dict:
    """A reading (metres) -> the observation builder's world state (VMAS units, batch of one)."""
    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float32))[None]
    mpu = metres_per_unit
    state = {"pos": t(reading.pos / mpu), "vel": t(reading.vel / mpu), "rot": t(reading.rot)}
    if reading.goals is not None:
        state["goal"] = t(reading.goals / mpu)
    if reading.box_pos is not None:
        state.update(box_pos=t(reading.box_pos / mpu), box_rot=t(np.array(reading.box_rot)).reshape(1),
                     box_vel=t(reading.box_vel / mpu), goal=t(reading.goal / mpu))
    return state


class Observer:
    """Every robot's observation [N, O] from a world state (``reading_to_units``), with the task's own
    scenario's builder."""

    def __init__(self, task):
        if task.make_scenario is None or task.robot is None:
            raise ValueError(f"{task.name} is not a robot task (robot_navigation or block_pushing)")
        self.scenario = task.make_scenario()
        if task.name == "robot_navigation":
            self.scenario.agent_radius = self.scenario.profile.footprint_radius / self.scenario.arena.metres_per_unit

    def __call__(self, state: dict) -> torch.Tensor:
        return self.scenario.observe(state)[0]


def _body(dx: torch.Tensor, dy: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """World-frame offsets -> (ahead, left) in a robot's frame."""
    return torch.stack([cos * dx + sin * dy, -sin * dx + cos * dy], dim=-1)


def mock_lidar(pos: torch.Tensor, rot: torch.Tensor, radius: float, lidar_range: float, n_rays: int) -> torch.Tensor:
    """[B, N, n_rays]: for each robot, range minus the distance along each ray to the nearest other robot's
    disc (of ``radius``), or 0 where no robot is within range on that ray."""
    B, N, _ = pos.shape
    angles = rot[..., None] + torch.arange(n_rays, dtype=pos.dtype) * (2 * math.pi / n_rays)  # [B, N, R]
    d = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1)  # [B, N, R, 2]
    rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, N(from), N(to), 2]
    proj = torch.einsum("bnrk,bnmk->bnrm", d, rel)  # distance along ray r of robot n to robot m's centre
    closest2 = (rel**2).sum(-1)[:, :, None, :] - proj**2  # squared distance of the centre from the ray
    inside = radius**2 - closest2
    hit = torch.where(inside >= 0, proj - torch.sqrt(inside.clamp(min=0)), torch.full_like(proj, math.inf))
    hit = torch.where(hit >= 0, hit, torch.full_like(hit, math.inf))  # behind the robot
    overlapping = ((rel**2).sum(-1) < radius**2)[:, :, None, :].expand_as(hit)  # pressed into another robot
    hit = torch.where(overlapping, torch.zeros_like(hit), hit)
    self_mask = torch.eye(N, dtype=torch.bool)[None, :, None, :]
    hit = torch.where(self_mask, torch.full_like(hit, math.inf), hit)
    nearest = hit.min(-1).values.clamp(max=lidar_range)
    return lidar_range - nearest


def navigation_observation(pos: torch.Tensor, vel: torch.Tensor, rot: torch.Tensor, goal: torch.Tensor,
                           radius: float, lidar_range: float, n_rays: int) -> torch.Tensor:
    """pos, vel, goal [B, N, 2], rot [B, N] -> [B, N, 8 + n_rays] (module docstring)."""
    cos, sin = torch.cos(rot), torch.sin(rot)
    to_goal = _body(goal[..., 0] - pos[..., 0], goal[..., 1] - pos[..., 1], cos, sin)
    lidar = mock_lidar(pos, rot, radius, lidar_range, n_rays)
    return torch.cat([pos, vel, cos[..., None], sin[..., None], to_goal, lidar], dim=-1)


def pushing_observation(pos: torch.Tensor, vel: torch.Tensor, rot: torch.Tensor, box_pos: torch.Tensor,
                        box_rot: torch.Tensor, box_vel: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """pos, vel [B, N, 2], rot [B, N]; box_pos, box_vel, goal [B, 2], box_rot [B] -> [B, N, 14]."""
    cos, sin = torch.cos(rot), torch.sin(rot)
    N = pos.shape[1]
    box = box_pos[:, None, :].expand(-1, N, -1)
    to_box = _body(box[..., 0] - pos[..., 0], box[..., 1] - pos[..., 1], cos, sin)
    relative = box_rot[:, None] - rot
    goal_from_box = (goal - box_pos)[:, None, :].expand(-1, N, -1)
    return torch.cat([pos, vel, cos[..., None], sin[..., None], to_box, torch.cos(relative)[..., None],
                      torch.sin(relative)[..., None], goal_from_box, box_vel[:, None, :].expand(-1, N, -1)], dim=-1)
