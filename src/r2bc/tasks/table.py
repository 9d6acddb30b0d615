"""The named tasks, in one visible place, and ``get_task``: any task from its name.

Every scenario setting, horizon and agent count that r2bc uses for a named task stands in ``TASKS`` below. The
settings follow BenchMARL's VMAS task configs (``benchmarl/conf/task/vmas/*.yaml``) except the agent counts,
which follow the paper (section V-A): 3 agents for balance and transport, where BenchMARL uses 4. The robot
tasks (section VI) are differential-drive scenarios of r2bc's own (r2bc.tasks.robots).

Adding another VMAS scenario as a named task is one more ``Task(...)`` entry in ``TASKS`` (and, if "success"
means something other than VMAS's ``done``, a ``success`` function); any other scenario is a task by name
already (``vmas:<scenario>``, r2bc.tasks.vmas).
"""

from __future__ import annotations

import dataclasses
import os
import re
from typing import Optional

from r2bc.tasks.robots.profiles import ARENA, HERO
from r2bc.tasks.robots.scenarios import BlockPushing, RobotNavigation, action_bounds
from r2bc.tasks.task import Task, balance_success, buzz_wire_success
from r2bc.tasks.vmas import (
    VMAS_PREFIX,
    VMAS_TASK_HELP,
    parse_value,
    parse_vmas_name,
    task_from_file,
    vmas_task,
    vmas_task_name,
)

TASKS: dict[str, Task] = {
    task.name: task
    for task in [
        Task(
            "navigation",
            "navigation",
            n_agents=3,
            kwargs=dict(
                collisions=True,
                agents_with_same_goal=1,
                split_goals=False,
                observe_all_goals=False,
                shared_rew=False,
                lidar_range=0.35,
                agent_radius=0.1,
            ),
            has_heuristic=True,
        ),
        Task(
            "balance",
            "balance",
            n_agents=3,
            kwargs=dict(random_package_pos_on_line=True, package_mass=5),
            success=balance_success,
            has_heuristic=True,
        ),
        Task(
            "buzz_wire",
            "buzz_wire",
            n_agents=2,
            kwargs=dict(random_start_angle=True, collision_reward=-10),
            success=buzz_wire_success,
            passes_n_agents=False,
        ),
        Task(
            "transport",
            "transport",
            n_agents=3,
            kwargs=dict(n_packages=1, package_width=0.15, package_length=0.15, package_mass=50),
            has_heuristic=True,
        ),
    ]
}


def _robot_tasks() -> list[Task]:
    """The robot tasks (paper section VI), built for the shipped HeRo profile and arena (r2bc.tasks.robots)."""
    low, high = action_bounds(HERO, ARENA)
    units = (f"forward velocity (VMAS units/s; 1 unit = {ARENA.metres_per_unit} m)", "angular velocity (rad/s)")
    common = dict(n_agents=3, action_low=low, action_high=high, action_units=units, controls="forward-turn",
                  robot=HERO.name)
    return [
        Task("robot_navigation", "robot_navigation", horizon=300, make_scenario=RobotNavigation,
             kwargs=dict(collisions=True, agents_with_same_goal=1, split_goals=False, observe_all_goals=False,
                         shared_rew=False), **common),
        Task("block_pushing", "block_pushing", horizon=300, make_scenario=BlockPushing, **common),
    ]


TASKS.update({task.name: task for task in _robot_tasks()})
PAPER_TASKS = ("navigation", "balance", "buzz_wire", "transport")
"""The paper's four simulated tasks (section V); the others are the robot tasks (section VI)."""


def team_variant(name: str) -> Task:
    """A named task with another team size or horizon: ``navigation[agents=6]``, ``balance[agents=4,horizon=150]``
    (the N-scaling study). Everything else stays the named task's."""
    base, _, rest = name.partition("[")
    settings = parse_vmas_name(VMAS_PREFIX + "x[" + rest)[1] if rest else {}
    task = TASKS[base]
    if set(settings) - {"agents", "horizon"}:
        raise ValueError(f"task {name!r}: a named task takes agents and horizon only; its scenario's other "
                         f"settings are fixed (use vmas:{task.scenario} to set them)")
    agents, horizon = int(settings.get("agents", task.n_agents)), int(settings.get("horizon", task.horizon))
    if agents != task.n_agents and not task.passes_n_agents:
        raise ValueError(f"{base} has a fixed team of {task.n_agents} agents")
    if agents < 1 or horizon < 1:
        raise ValueError(f"task {name!r}: agents and horizon must be >= 1")
    canonical = base + "".join(f"[{','.join(parts)}]" for parts in [
        [f"agents={agents}"] * (agents != task.n_agents) + [f"horizon={horizon}"] * (horizon != task.horizon)] if parts)
    return dataclasses.replace(task, name=canonical, n_agents=agents, horizon=horizon) if canonical != base else task


def get_task(name: str) -> Task:
    """The task called ``name`` (a named task, a named task with another team size ``navigation[agents=6]``,
    ``vmas:<scenario>[...]``, or a task file), or a clear error."""
    if name in TASKS:
        return TASKS[name]
    if name.startswith(VMAS_PREFIX):
        return vmas_task(name)
    if name.partition("[")[0] in TASKS and name.endswith("]"):
        return team_variant(name)
    if name.endswith(".json") and os.path.isfile(name):
        return vmas_task(task_from_file(name))
    raise ValueError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}, or {VMAS_TASK_HELP}")



def task_slug(task: Task) -> str:
    """A file name for a task's name (``vmas:dispersion[agents=4]`` -> ``vmas_dispersion_agents=4``)."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", task.name).strip("_")


def resolve_task(name: str, agents: Optional[int] = None, horizon: Optional[int] = None,
                 scenario_args: tuple = (), success: Optional[str] = None) -> str:
    """A task as the command line gives it — a name or a task file, with --agents, --horizon, --scenario-arg
    key=value and --success — as its canonical name (what run folders and sessions store), checked now: a
    bad scenario, kwarg or agent count is a one-line error here."""
    if name.endswith(".json"):
        if not os.path.isfile(name):
            raise FileNotFoundError(f"no task file {name}")
        name = task_from_file(name)
    if not name.startswith(VMAS_PREFIX):
        if scenario_args or success:
            raise ValueError(f"--scenario-arg and --success are for vmas:<scenario> tasks; {name} is a named task "
                             f"with its own settings (--agents and --horizon change its team size and horizon)")
        if horizon is not None and horizon < 1:
            raise ValueError(f"--horizon must be >= 1 (steps per episode), got {horizon}")
        if agents is not None or horizon is not None:
            base = get_task(name.partition("[")[0])
            agents = agents if agents is not None else base.n_agents
            horizon = horizon if horizon is not None else base.horizon
            if (agents, horizon) != (base.n_agents, base.horizon):  # a default spelled out is the same task
                name = f"{base.name}[agents={agents},horizon={horizon}]"
            else:
                name = base.name
        return get_task(name).name
    scenario, settings = parse_vmas_name(name)
    for item in scenario_args:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--scenario-arg {item!r} is not KEY=VALUE")
        settings[key] = parse_value(value)
    agents = agents if agents is not None else settings.pop("agents", None)
    horizon = horizon if horizon is not None else settings.pop("horizon", None)
    if horizon is not None and int(horizon) < 1:
        raise ValueError(f"--horizon must be >= 1 (steps per episode), got {horizon}")
    success = success or settings.pop("success", None)
    if agents is not None:  # the scenario's own team size, spelled out, names the same task
        default = get_task(vmas_task_name(scenario, None, horizon, settings, success))
        if default.n_agents == int(agents):
            agents = None
    canonical = vmas_task_name(scenario, agents, horizon, settings, success)
    get_task(canonical)
    return canonical
