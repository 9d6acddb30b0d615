"""VMAS scenarios shaped like the paper's robot experiments (section VI): differential-drive robots.

Both take a ``RobotProfile`` and an ``Arena`` (r2bc.tasks.robots.profiles). The robots follow VMAS's
differential-drive dynamics (``DiffDrive``, RK4): an action is (v, w), forward velocity in VMAS units per
second and angular velocity in rad/s, clamped to the profile's limits. They have no drag of their own (their
motors hold the commanded velocity; measured in tests/test_robot.py: a forward command moves v * dt a step);
the box keeps VMAS's drag, like friction with the floor. Both start every robot at a random heading, and both
compute their observations with r2bc.tasks.robots.observe, the function the deployment loop calls on tracked
poses.
"""

from __future__ import annotations

import math

import torch
from vmas.scenarios.navigation import Scenario as VmasNavigation
from vmas.scenarios.transport import Scenario as VmasTransport
from vmas.simulator.core import Agent, Box, Landmark, Sphere, World
from vmas.simulator.dynamics.diff_drive import DiffDrive
from vmas.simulator.utils import Color

from r2bc.tasks.robots.observe import navigation_observation, pushing_observation
from r2bc.tasks.robots.profiles import ARENA, HERO, Arena, RobotProfile


def _drive_differentially(world: World, agent: Agent, profile: RobotProfile, arena: Arena) -> None:
    agent.dynamics = DiffDrive(world, integration="rk4")
    agent.dynamics.agent = agent
    agent.action._u_range = [profile.max_linear / arena.metres_per_unit, profile.max_angular]
    agent.action._u_multiplier = [1.0, 1.0]
    agent.action._u_range_tensor = agent.action._u_multiplier_tensor = None
    agent._drag = 0.0


def _random_headings(world: World, env_index) -> None:
    for agent in world.agents:
        if env_index is None:
            rot = (torch.rand(world.batch_dim, 1, device=world.device) * 2 - 1) * math.pi
        else:
            rot = (torch.rand(1, device=world.device) * 2 - 1) * math.pi
        agent.set_rot(rot, batch_index=env_index)


def action_bounds(profile: RobotProfile, arena: Arena) -> tuple[tuple, tuple]:
    v, w = profile.max_linear / arena.metres_per_unit, profile.max_angular
    return (-v, -w), (v, w)


class RobotNavigation(VmasNavigation):
    """VMAS navigation with differential-drive robots: each robot to its own coloured goal, collisions
    penalised, a mock LiDAR of the other robots."""

    def __init__(self, profile: RobotProfile = HERO, arena: Arena = ARENA, n_rays: int = 12,
                 lidar_range_m: float = 0.25):
        super().__init__()
        self.profile, self.arena, self.rays = profile, arena, n_rays
        self.lidar_range_units = lidar_range_m / arena.metres_per_unit

    def make_world(self, batch_dim: int, device, **kwargs):
        mpu = self.arena.metres_per_unit
        kwargs.setdefault("agent_radius", self.profile.footprint_radius / mpu)
        kwargs["lidar_range"] = self.lidar_range_units
        kwargs["n_lidar_rays"] = self.rays
        sx, sy = self.arena.semidim_units
        # spawn inside the arena, one robot's width from its edges
        kwargs.setdefault("world_spawning_x", sx - 2 * kwargs["agent_radius"])
        kwargs.setdefault("world_spawning_y", sy - 2 * kwargs["agent_radius"])
        world = super().make_world(batch_dim, device, **kwargs)
        for agent in world.agents:
            _drive_differentially(world, agent, self.profile, self.arena)
            agent._sensors = []  # the mock LiDAR of r2bc.tasks.robots.observe replaces VMAS's ray casting
        self._observed = None
        return world

    def reset_world_at(self, env_index: int = None):
        super().reset_world_at(env_index)
        _random_headings(self.world, env_index)
        self._observed = None

    def world_state(self) -> dict:
        """What an overhead tracker reports: every robot's pose and velocity, every goal."""
        agents = self.world.agents
        return {"pos": torch.stack([a.state.pos for a in agents], 1), "vel": torch.stack([a.state.vel for a in agents], 1),
                "rot": torch.stack([a.state.rot[:, 0] for a in agents], 1),
                "goal": torch.stack([a.goal.state.pos for a in agents], 1)}

    def observe(self, state: dict) -> torch.Tensor:
        return navigation_observation(state["pos"], state["vel"], state["rot"], state["goal"],
                                      self.agent_radius, self.lidar_range_units, self.rays)

    def observation(self, agent: Agent):
        index = self.world.agents.index(agent)
        if index == 0 or self._observed is None:
            self._observed = self.observe(self.world_state())
        return self._observed[:, index]


class BlockPushing(VmasTransport):
    """Three differential-drive robots push an elongated box into a goal region; the reward is the box's
    progress toward the goal (VMAS transport's shaping, 100 per unit of distance), as in the paper's metric."""

    def __init__(self, profile: RobotProfile = HERO, arena: Arena = ARENA, box_length_m: float = 0.30,
                 box_width_m: float = 0.08, box_mass: float = 2.5, goal_radius_m: float = 0.12,
                 spawn_fraction: float = 0.8):
        super().__init__()
        self.profile, self.arena = profile, arena
        mpu = arena.metres_per_unit
        self.box_length, self.box_width = box_length_m / mpu, box_width_m / mpu
        self.box_mass, self.goal_radius, self.spawn_fraction = box_mass, goal_radius_m / mpu, spawn_fraction

    def make_world(self, batch_dim: int, device, **kwargs):
        n_agents = kwargs.pop("n_agents", 3)
        if kwargs:
            raise ValueError(f"block pushing takes n_agents only, got {sorted(kwargs)}")
        mpu = self.arena.metres_per_unit
        self.n_packages = 1
        self.package_length, self.package_width, self.package_mass = self.box_length, self.box_width, self.box_mass
        self.shaping_factor = 100
        self.agent_radius = self.profile.footprint_radius / mpu
        sx, sy = self.arena.semidim_units
        self.world_semidim = self.spawn_fraction * min(sx, sy)
        world = World(batch_dim, device, x_semidim=sx, y_semidim=sy)
        for i in range(n_agents):
            agent = Agent(name=f"agent_{i}", shape=Sphere(self.agent_radius))
            world.add_agent(agent)
            _drive_differentially(world, agent, self.profile, self.arena)
        goal = Landmark(name="goal", collide=False, shape=Sphere(radius=self.goal_radius), color=Color.LIGHT_GREEN)
        world.add_landmark(goal)
        box = Landmark(name="box", collide=True, movable=True, rotatable=True, mass=self.box_mass,
                       shape=Box(length=self.box_length, width=self.box_width), color=Color.GREEN)
        box.goal = goal
        self.packages = [box]
        world.add_landmark(box)
        self._observed = None
        return world

    def reset_world_at(self, env_index: int = None):
        super().reset_world_at(env_index)
        _random_headings(self.world, env_index)
        self._observed = None

    def world_state(self) -> dict:
        agents, box = self.world.agents, self.packages[0]
        return {"pos": torch.stack([a.state.pos for a in agents], 1), "vel": torch.stack([a.state.vel for a in agents], 1),
                "rot": torch.stack([a.state.rot[:, 0] for a in agents], 1), "box_pos": box.state.pos,
                "box_rot": box.state.rot[:, 0], "box_vel": box.state.vel, "goal": box.goal.state.pos}

    def observe(self, state: dict) -> torch.Tensor:
        return pushing_observation(state["pos"], state["vel"], state["rot"], state["box_pos"], state["box_rot"],
                                   state["box_vel"], state["goal"])

    def observation(self, agent: Agent):
        index = self.world.agents.index(agent)
        if index == 0 or self._observed is None:
            self._observed = self.observe(self.world_state())
        return self._observed[:, index]
