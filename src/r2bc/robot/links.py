"""Links: where deployment reads poses and sends velocity commands.

Both speak metres, seconds and radians (the deployment converts to and from VMAS units at its edge):
``read()`` -> a ``Reading`` (r2bc.tasks.robots.observe: every robot's pose and velocity, the box, the goals,
how old each robot's pose is and whether its tracker froze), ``send(commands [N, 2])`` with (v m/s, w rad/s)
per robot, ``stop_robots()`` -> whether the zeros went out, ``close()``. Both deliver *poses* only and leave
velocities, ages and frozen trackers to the one estimator, r2bc.robot.tracking, exactly as a real tracker's
poses would be.

- ``SimLink``: VMAS stands in for the arena (the robot task's own scenario, one episode from a seed), with
  sim-to-real perturbations: actuation noise and lag, tracking noise, dropped and bunched frames, another drag
  for the box. ``advance()`` moves the simulated arena one control period.
- ``RosbridgeLink`` (r2bc.robot.rosbridge): the robots, through a rosbridge v2 server.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from r2bc.robot.tracking import Tracking, TrackingSettings
from r2bc.tasks import make_env, reset_episodes
from r2bc.tasks.robots.observe import Reading
from r2bc.tasks.robots.profiles import ARENA, PROFILES


@dataclass(frozen=True)
class Perturbations:
    actuation_noise: float = 0.0
    """Relative standard deviation of each executed velocity (0.1: 10% noise)."""
    actuation_lag: int = 0
    """Control periods between a command and its effect."""
    tracking_noise: float = 0.0
    """Standard deviation of tracked positions (m); headings get the same in radians per 0.1 m."""
    dropped_frames: float = 0.0
    """Probability that a tracked pose is lost in a period (its age grows)."""
    bunched_frames: float = 0.0
    """Probability that a tracked pose is held back a period and arrives together with the next (each with its
    own stamp), as a congested network delivers them."""
    box_drag: Optional[float] = None
    """The box's drag (VMAS's default 0.25): friction with another floor."""
    seed: int = 0

    @property
    def any(self) -> bool:
        return bool(self.actuation_noise or self.actuation_lag or self.tracking_noise or self.dropped_frames
                    or self.bunched_frames or self.box_drag is not None)


class LinkLost(RuntimeError):
    """The link to the robots went away."""


def robot_names(n: int) -> list[str]:
    return [f"robot {i}" for i in range(n)]


class SimLink:
    """A VMAS arena behind the link (module docstring). ``returns`` accumulates the task's team reward. Its
    tracker stamps every pose with the simulated time; poses arrive when the period they were captured in ends
    (a bunched one a period later)."""

    def __init__(self, task, seed: int, perturbations: Perturbations = Perturbations(), arena=None,
                 settings: TrackingSettings = TrackingSettings()):
        self.task, self.perturb, self.arena = task, perturbations, arena or ARENA
        self.env = make_env(task, 1)
        reset_episodes(self.env, [seed])
        self.scenario = self.env.scenario
        if perturbations.box_drag is not None and hasattr(self.scenario, "packages"):
            self.scenario.packages[0]._drag = perturbations.box_drag
        self.rng = np.random.default_rng(perturbations.seed)
        N = task.n_agents
        self.robots = robot_names(N)
        self.box = "box" if task.name == "block_pushing" else None
        self.tracking = Tracking(self.robots + ([self.box] if self.box else []), PROFILES[task.robot], settings)
        self.pending = [np.zeros((N, 2))] * perturbations.actuation_lag
        self.command = np.zeros((N, 2))
        self.t = 0.0
        self.held: list[tuple] = []
        self.sent: list[np.ndarray] = []
        self.returns = 0.0
        self.done = False
        self._capture(first=True)

    def _capture(self, first: bool = False) -> None:
        """The tracker's poses of this period, perturbed, into the estimator."""
        state = {k: v.numpy()[0].astype(np.float64) for k, v in self.scenario.world_state().items()}
        mpu, p = self.arena.metres_per_unit, self.perturb
        poses = [(name, state["pos"][i] * mpu, state["rot"][i]) for i, name in enumerate(self.robots)]
        if self.box:
            poses.append((self.box, state["box_pos"] * mpu, float(state["box_rot"])))
            self.box_goal = state["goal"] * mpu
        self.goals = state["goal"] * mpu if state.get("goal") is not None and state["goal"].ndim == 2 else None
        for name, pos, rot in self.held:  # last period's bunched poses arrive now, before this period's
            self.tracking.pose(name, pos, rot, stamp=self.t - self.task.dt, arrival=self.t)
        self.held = []
        for name, pos, rot in poses:
            if p.tracking_noise:
                pos = pos + self.rng.normal(0, p.tracking_noise, 2)
                rot = rot + self.rng.normal(0, p.tracking_noise * 10)
            if not first and self.rng.random() < p.dropped_frames:
                continue
            if not first and self.rng.random() < p.bunched_frames:
                self.held.append((name, pos, rot))
                continue
            self.tracking.pose(name, pos, rot, stamp=self.t, arrival=self.t)

    def read(self) -> Reading:
        extra = {"goals": self.goals} if self.goals is not None else {"goal": self.box_goal}
        return self.tracking.reading(self.robots, self.t, box=self.box, **extra)

    def send(self, commands: np.ndarray) -> None:
        self.command = np.array(commands, dtype=np.float64)
        self.sent.append(self.command.copy())
        self.tracking.commanded(self.robots, self.command, self.t)

    def stop_robots(self) -> bool:
        self.send(np.zeros((self.task.n_agents, 2)))
        return True

    def advance(self) -> None:
        """One control period of the simulated arena under the commands sent (lagged, noisy)."""
        self.pending.append(self.command)
        executed = self.pending.pop(0)
        if self.perturb.actuation_noise:
            executed = executed * (1 + self.rng.normal(0, self.perturb.actuation_noise, executed.shape))
        units = executed.copy()
        units[:, 0] /= self.arena.metres_per_unit
        action = self.task.clamp(torch.tensor(units, dtype=torch.float32))
        _, rews, dones, _ = self.env.step(self.task.env_actions(action[None]))
        if not self.done:
            self.returns += float(torch.stack(rews).mean())
        self.done = self.done or bool(dones[0])
        self.t += self.task.dt
        self._capture()

    def health(self) -> dict:
        return {"poses": self.tracking.poses, "refused": dict(self.tracking.refused)}

    def close(self) -> None:
        pass
