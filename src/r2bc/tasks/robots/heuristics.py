"""Scripted controllers for the robot tasks, acting on the robots' own observations (r2bc.tasks.robots.observe).

They play the part VMAS's HeuristicPolicy plays for its scenarios: a demonstrator that needs no training, and
a start for MAPPO (``r2bc expert train --init-from-heuristic``). Both steer a differential-drive robot to a
point: turn toward it, drive forward in proportion to the distance and to how well it faces it.
"""

from __future__ import annotations

import torch


def _steer(pos, cos, sin, target, v_max: float, w_max: float, k_v: float = 3.0, k_w: float = 4.0, reverse=False):
    """(v, w) that drive a robot at pos (heading cos, sin) toward target; [..., 2] each."""
    e = target - pos
    heading = torch.atan2(sin, cos)
    alpha = torch.atan2(e[..., 1], e[..., 0]) - heading
    alpha = torch.atan2(torch.sin(alpha), torch.cos(alpha))  # wrap to [-pi, pi]
    dist = torch.linalg.vector_norm(e, dim=-1)
    v = (k_v * dist * torch.cos(alpha).clamp(min=0)).clamp(max=v_max)
    w = (k_w * alpha).clamp(-w_max, w_max)
    return torch.stack([v, w], dim=-1)


def navigation_heuristic(task):
    """Each robot straight to its goal (it ignores the others: it collides, as VMAS's navigation heuristic)."""
    v_max, w_max = task.action_high

    def act(obs: torch.Tensor) -> torch.Tensor:
        pos, cos, sin = obs[..., 0:2], obs[..., 4], obs[..., 5]
        ahead, left = obs[..., 6], obs[..., 7]
        goal = pos + torch.stack([cos * ahead - sin * left, sin * ahead + cos * left], dim=-1)
        return _steer(pos, cos, sin, goal, v_max, w_max)

    return act


def pushing_heuristic(task, box_length: float, robot_radius: float, spread: float = 0.09):
    """Every robot to its place behind the box (on the far side from the goal, the three side by side), then
    forward through the box toward the goal."""
    v_max, w_max = task.action_high

    def act(obs: torch.Tensor) -> torch.Tensor:
        pos, cos, sin = obs[..., 0:2], obs[..., 4], obs[..., 5]
        ahead, left = obs[..., 6], obs[..., 7]
        box = pos + torch.stack([cos * ahead - sin * left, sin * ahead + cos * left], dim=-1)
        goal = box + obs[..., 10:12]
        d = goal - box
        d = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp(min=1e-6)
        perp = torch.stack([-d[..., 1], d[..., 0]], dim=-1)
        N = obs.shape[-2]
        lateral = (torch.arange(N, dtype=obs.dtype) - (N - 1) / 2) * spread  # [N]
        place = box - d * (box_length / 2 + 2 * robot_radius) + perp * lateral[:, None]
        # behind the box along d, and near its place: push; otherwise go round to the place first
        behind = ((pos - box) * d).sum(-1) < -(box_length / 4)
        near = torch.linalg.vector_norm(pos - place, dim=-1) < 2.5 * robot_radius
        staging = box - d * (box_length / 2 + 5 * robot_radius) + perp * lateral[:, None]
        target = torch.where((behind & near)[..., None], goal + perp * lateral[:, None],
                             torch.where(behind[..., None], place, staging))
        return _steer(pos, cos, sin, target, v_max, w_max)

    return act


def robot_heuristic(task):
    """The scripted controller of a robot task, or None."""
    if task.name == "robot_navigation":
        return navigation_heuristic(task)
    if task.name == "block_pushing":
        scenario = task.make_scenario()
        return pushing_heuristic(task, scenario.box_length, scenario.profile.footprint_radius
                                 / scenario.arena.metres_per_unit)
    return None
