"""The world as the page draws it: geometry once per episode, poses every tick — state, not pixels.

``geometry`` lists every entity of a VMAS world (shape, size, colour, which goal belongs to which agent),
``poses`` their [x, y, rotation] (tens of floats a tick). A deployment's page draws what the tracker reports:
``show_reading`` puts a link's reading (metres) into a display env, and ``replay_message`` turns a deployment
log into the page's replay from its logged poses (a real deployment cannot be re-simulated).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import torch

from r2bc.storage.deployments import read_log
from r2bc.tasks import Task, make_env, reset_episodes
from r2bc.tasks.robots.observe import Reading
from r2bc.tasks.robots.profiles import ARENA

#: The part of the world the page shows: [x min, x max, y min, y max] in VMAS units.
VIEW = [-1.25, 1.25, -1.25, 1.25]
#: Agent colours on the page, in agent order (colour-blind-safe Okabe-Ito, then more).
PALETTE = [("blue", "#0072B2"), ("orange", "#E69F00"), ("green", "#009E73"), ("pink", "#CC79A7"),
           ("sky blue", "#56B4E9"), ("vermilion", "#D55E00"), ("yellow", "#F0E442"), ("grey", "#999999")]


def agent_colour(i: int) -> tuple[str, str]:
    """(name, hex) of agent i's colour: the card says "You control robot 2 (orange)"."""
    return PALETTE[i % len(PALETTE)]


def _hex(color) -> str:
    value = getattr(color, "value", color)
    r, g, b = (float(c) for c in list(value)[:3])
    return "#{:02x}{:02x}{:02x}".format(*(max(0, min(255, round(255 * c))) for c in (r, g, b)))


def geometry(env, task: Task) -> list[dict]:
    """Every entity of the world: name, whether it is an agent (and which), its shape and size in VMAS units,
    its colour, and for goals the agent they belong to."""
    agents = env.world.agents
    owner = {}
    for i, agent in enumerate(agents):
        goal = getattr(agent, "goal", None)
        if goal is not None:
            owner[goal.name] = i
    out = []
    for entity in env.world.entities:
        shape = entity.shape
        kind = type(shape).__name__.lower()
        item = {"name": entity.name, "shape": kind, "collide": bool(entity.collide), "color": _hex(entity.color)}
        if kind == "sphere":
            item["radius"] = float(shape.radius)
        elif kind == "box":
            item["length"], item["width"] = float(shape.length), float(shape.width)
        elif kind == "line":
            item["length"] = float(shape.length)
        if entity in agents:
            item["agent"] = agents.index(entity)
            item["color"] = agent_colour(item["agent"])[1]
        elif entity.name in owner:
            item["goal_of"] = owner[entity.name]
            item["color"] = agent_colour(owner[entity.name])[1]
        out.append(item)
    return out


class Preview:
    """The arena at an episode's initial state, for the page to draw before the episode starts: the person sees
    their robot and its goal where they will be (its own env, so the live one is left as it is)."""

    def __init__(self, task: Task):
        self.task, self._env, self._seed, self._message = task, None, None, None

    def __call__(self, seed: int) -> dict:
        if seed != self._seed:
            if self._env is None:
                self._env = make_env(self.task, 1)
            reset_episodes(self._env, [seed])
            self._seed = seed
            self._message = {"geometry": geometry(self._env, self.task), "poses": poses(self._env), "view": VIEW}
        return self._message


def poses(env) -> list[list[float]]:
    """[x, y, rotation] of every entity (env of one), in the order of ``geometry``."""
    return [[round(float(e.state.pos[0, 0]), 5), round(float(e.state.pos[0, 1]), 5), round(float(e.state.rot[0, 0]), 5)]
            for e in env.world.entities]


def lidar_rays(task: Task, obs: torch.Tensor, agent: int) -> Optional[list[float]]:
    """Ray lengths of ``agent``'s LiDAR from its observation (navigation: 12 rays, range 0.35), or None."""
    if task.name != "navigation":
        return None
    values = obs[agent, 6:18]
    return [round(float(0.35 - v), 4) for v in values]  # VMAS navigation observes range - distance


def show_reading(env, reading: Reading, metres_per_unit: float) -> list[list[float]]:
    """Put a reading (metres) into a display env's entities and return their poses for the page: the robots,
    their goals (navigation), the box and its goal (block pushing); everything else stays as the env has it."""
    tensor = lambda a: torch.tensor(np.asarray(a, dtype=np.float32) / metres_per_unit)[None]
    for i, agent in enumerate(env.world.agents):
        agent.set_pos(tensor(reading.pos[i]), batch_index=None)
        agent.set_rot(torch.tensor([[float(reading.rot[i])]]), batch_index=None)
        if reading.goals is not None and getattr(agent, "goal", None) is not None:
            agent.goal.set_pos(tensor(reading.goals[i]), batch_index=None)
    if reading.box_pos is not None:
        box = env.scenario.packages[0]
        box.set_pos(tensor(reading.box_pos), batch_index=None)
        box.set_rot(torch.tensor([[float(reading.box_rot)]]), batch_index=None)
        box.goal.set_pos(tensor(reading.goal), batch_index=None)
    return poses(env)


def replay_message(path: Path, task: Task, index: int) -> dict:
    """A deployment log as the page's replay: the frames drawn from its logged poses, not re-simulated."""
    readings, meta = read_log(path, task)
    display = make_env(task, 1)
    reset_episodes(display, [int(meta.get("seed", 0))])
    geo = geometry(display, task)
    frames = [show_reading(display, r, ARENA.metres_per_unit) for r in readings]
    robots = sorted({it["robot"] for it in meta.get("interventions", [])})
    record = {**meta, "agents": robots}
    return {"type": "replay", "kind": "deployment", "index": index, "record": record, "geometry": geo,
            "frames": frames, "dt": task.dt, "view": VIEW}
