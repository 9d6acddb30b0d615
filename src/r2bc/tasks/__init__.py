"""Tasks: VMAS scenarios with the settings r2bc uses, and the batched envs that run them.

    task.py        what a task is: scenario, agents, horizon, action bounds and units, success, goal distance
    table.py       the named tasks (the paper's four and the robot tasks), ``get_task``, ``resolve_task``
    vmas.py        any VMAS scenario as a task (``vmas:<scenario>[...]``), probed from VMAS
    envs.py        ``make_env``, seeded per-episode resets, observation sizes, initial-state namespaces
    heuristics.py  a task's scripted policy (VMAS's HeuristicPolicy, or a robot controller)
    robots/        the differential-drive robot tasks: profiles, scenarios, the observation builder
"""

from r2bc.tasks.envs import (
                             EVAL_NAMESPACE,
                             HELDOUT_NAMESPACE,
                             TRAIN_NAMESPACE,
                             VALIDATION_NAMESPACE,
                             WATCH_NAMESPACE,
                             check_device,
                             episode_seed,
                             make_env,
                             observation_size,
                             reset_episodes,
)
from r2bc.tasks.table import PAPER_TASKS, TASKS, get_task, resolve_task, task_slug
from r2bc.tasks.task import CONTROL_PERIOD, HORIZON, Task, goal_distance
from r2bc.tasks.vmas import VMAS_PREFIX, VMAS_TASK_HELP

__all__ = ["CONTROL_PERIOD", "EVAL_NAMESPACE", "HELDOUT_NAMESPACE", "HORIZON", "PAPER_TASKS", "TASKS", "TRAIN_NAMESPACE",
           "VALIDATION_NAMESPACE", "VMAS_PREFIX", "VMAS_TASK_HELP", "WATCH_NAMESPACE", "Task", "check_device",
           "episode_seed", "get_task", "goal_distance", "make_env", "observation_size", "reset_episodes",
           "resolve_task", "task_slug"]
