"""The paper's four VMAS tasks, in one visible place, and the one function that builds a batched env.

Every scenario setting, horizon and agent count that r2bc uses stands in ``TASKS`` below. The settings follow
BenchMARL's VMAS task configs (``benchmarl/conf/task/vmas/*.yaml``) except the agent counts, which follow the
paper (section V-A): 3 agents for balance and transport, where BenchMARL uses 4.

The episode return (defined once, used everywhere — expert training reports, evaluation, normalization):
    the sum over steps t = 0 .. T-1 of the team reward (the mean over agents of each agent's VMAS reward),
    counting steps up to and including the first step whose ``done`` is true and nothing after it.
VMAS keeps simulating and paying rewards after ``done`` (balance's random policy would score -203 instead of
about -9.6 because the -10 fall penalty keeps arriving), so the mask matters.

Adding another VMAS scenario as a task is one more ``Task(...)`` entry in ``TASKS`` (and, if "success" means
something other than VMAS's ``done``, a ``success`` function).
"""

from __future__ import annotations

import os
import random
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import torch
import vmas
from vmas.simulator.environment import Environment

#: Horizon of every task: BenchMARL's VMAS configs use max_steps 100 for all four.
HORIZON = 100
#: VMAS's world step for these scenarios (their default dt): the control period, 10 Hz.
CONTROL_PERIOD = 0.1


def _success_on_done(scenario) -> torch.Tensor:
    return scenario.done()


def _balance_success(scenario) -> torch.Tensor:
    # balance's done() also fires when the package or the line falls; success is the package on its goal.
    return scenario.world.is_overlapping(scenario.package, scenario.package.goal) & ~scenario.on_the_ground


def _buzz_wire_success(scenario) -> torch.Tensor:
    # buzz_wire's done() also fires on any collision; success is the ball at its goal (VMAS's own 0.01).
    return torch.linalg.vector_norm(scenario.ball.state.pos - scenario.goal.state.pos, dim=-1) <= 0.01


def goal_distance(scenario) -> Optional[torch.Tensor]:
    """How far the task is from done [B] (VMAS units): the packages' (balance, transport, block pushing) or the
    ball's (buzz wire) distance to their goal, else the agents' mean distance to their own goals (navigation);
    None for a scenario with no goals. The normalized score saturates where a policy that does not fail lands
    near the expert (buzz wire); this, with success, is what still separates methods there."""
    norm = lambda a, b: torch.linalg.vector_norm(a.state.pos - b.state.pos, dim=-1)
    packages = getattr(scenario, "packages", None) or ([scenario.package] if hasattr(scenario, "package") else [])
    if packages and all(getattr(p, "goal", None) is not None for p in packages):
        return torch.stack([norm(p, p.goal) for p in packages]).mean(0)
    if getattr(scenario, "ball", None) is not None and getattr(scenario, "goal", None) is not None:
        return norm(scenario.ball, scenario.goal)
    agents = scenario.world.agents
    if agents and all(getattr(a, "goal", None) is not None for a in agents):
        return torch.stack([norm(a, a.goal) for a in agents]).mean(0)
    return None


@dataclass(frozen=True)
class Task:
    """A VMAS scenario with the settings r2bc uses for it."""

    name: str
    """The name r2bc uses (``--task``)."""
    scenario: str
    """VMAS scenario name."""
    n_agents: int
    kwargs: dict = field(default_factory=dict)
    """Scenario kwargs passed to ``vmas.make_env`` (n_agents is added for scenarios that take it)."""
    horizon: int = HORIZON
    action_dim: int = 2
    action_low: tuple = (-1.0, -1.0)
    action_high: tuple = (1.0, 1.0)
    """Bounds of each action element, in ``action_units``. The rollout clamps to them, the random baseline draws
    within them, the policies' and the experts' tanh outputs are scaled to them, and demonstrations are fit in
    the unit box they map to (``to_unit``), so that no dimension dominates the loss by its units."""
    action_units: tuple = ("force x (VMAS units)", "force y (VMAS units)")
    controls: str = "holonomic"
    """How a person's stick maps to the action: holonomic (the stick is the force in screen directions, up is
    +y) or forward-turn (stick up is forward velocity, stick left is turning left)."""
    dt: float = CONTROL_PERIOD
    """Seconds of simulated time per step: the control period of a live session."""
    success: Callable = _success_on_done
    """scenario -> bool [B]: whether each env is in a success state now. An episode succeeds when this is
    true at some step up to its first ``done``."""
    passes_n_agents: bool = True
    """buzz_wire has exactly 2 agents and takes no n_agents kwarg."""
    has_heuristic: bool = False
    """Whether VMAS ships a ``HeuristicPolicy`` for the scenario."""
    make_scenario: Optional[Callable] = None
    """() -> a VMAS BaseScenario instance, for r2bc's own scenarios (the robot tasks); None: VMAS's named one."""
    robot: Optional[str] = None
    """The robot profile a robot task is built for (r2bc.robot.profiles)."""

    def __post_init__(self):
        for name in ("action_low", "action_high", "action_units"):
            if len(getattr(self, name)) != self.action_dim:
                raise ValueError(f"task {self.name}: {name} has {len(getattr(self, name))} entries, action_dim is "
                                 f"{self.action_dim}")
        if any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise ValueError(f"task {self.name}: every action_low must be below its action_high")

    @property
    def unit_bounds(self) -> bool:
        """Every action element is bounded by [-1, 1]: scaling to and from the unit box is the identity."""
        return all(lo == -1.0 for lo in self.action_low) and all(hi == 1.0 for hi in self.action_high)

    def clamp(self, action: torch.Tensor) -> torch.Tensor:
        if self.unit_bounds:
            return action.clamp(-1.0, 1.0)
        low, high = torch.tensor(self.action_low), torch.tensor(self.action_high)
        return torch.maximum(torch.minimum(action, high), low)

    def from_unit(self, u: torch.Tensor) -> torch.Tensor:
        """[-1, 1] per element (a tanh output, a stick) -> the task's action units."""
        if self.unit_bounds:
            return u
        low, high = torch.tensor(self.action_low), torch.tensor(self.action_high)
        return (high + low) / 2 + (high - low) / 2 * u

    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """The task's action units -> [-1, 1] per element; the inverse of ``from_unit``."""
        if self.unit_bounds:
            return action
        low, high = torch.tensor(self.action_low), torch.tensor(self.action_high)
        return (action - (high + low) / 2) / ((high - low) / 2)

    @property
    def episode_seconds(self) -> float:
        return self.horizon * self.dt

    def scenario_kwargs(self) -> dict:
        kwargs = dict(self.kwargs)
        if self.passes_n_agents:
            kwargs["n_agents"] = self.n_agents
        return kwargs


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
            success=_balance_success,
            has_heuristic=True,
        ),
        Task(
            "buzz_wire",
            "buzz_wire",
            n_agents=2,
            kwargs=dict(random_start_angle=True, collision_reward=-10),
            success=_buzz_wire_success,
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
    """The robot tasks (paper section VI), built for the shipped HeRo profile and arena (r2bc.robot)."""
    from r2bc.robot.profiles import ARENA, HERO
    from r2bc.robot.scenarios import BlockPushing, RobotNavigation, action_bounds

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


VMAS_PREFIX = "vmas:"
VMAS_TASK_HELP = ("vmas:<scenario> takes --agents N, --horizon T and --scenario-arg key=value (or a task file: "
                  '{"scenario": ..., "agents": ..., "horizon": ..., "kwargs": {...}, "success": "done" or '
                  '"attr:<scenario attribute or method giving a bool per env>"})')


def _value(text: str):
    """A command-line value: true/false, a number, or the text itself."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def vmas_task_name(scenario: str, agents: Optional[int] = None, horizon: Optional[int] = None,
                   kwargs: Optional[dict] = None, success: Optional[str] = None) -> str:
    """The canonical name of a VMAS scenario as a task: ``vmas:<scenario>[agents=4,horizon=100,key=value]``.
    It is all a run folder, a session or an exported contract stores, and ``get_task`` rebuilds the task from it."""
    settings = {**({"agents": agents} if agents is not None else {}), **({"horizon": horizon} if horizon else {}),
                **({"success": success} if success and success != "done" else {}),
                **{k: kwargs[k] for k in sorted(kwargs or {})}}
    inner = ",".join(f"{k}={v}" for k, v in settings.items())
    return f"{VMAS_PREFIX}{scenario}" + (f"[{inner}]" if inner else "")


def task_from_file(path: str) -> str:
    """A task file (JSON) -> the canonical task name."""
    import json

    try:
        spec = json.loads(open(path).read())
    except json.JSONDecodeError as exc:
        raise ValueError(f"task file {path} is not JSON ({exc.msg} at line {exc.lineno})") from None
    unknown = set(spec) - {"scenario", "agents", "horizon", "kwargs", "success"}
    if "scenario" not in spec or unknown:
        raise ValueError(f"task file {path} needs scenario and may have agents, horizon, kwargs, success"
                         + (f"; it has {sorted(unknown)}" if unknown else ""))
    return vmas_task_name(spec["scenario"], spec.get("agents"), spec.get("horizon"), spec.get("kwargs"),
                          spec.get("success"))


def _parse_vmas_name(name: str) -> tuple[str, dict]:
    body = name[len(VMAS_PREFIX):]
    scenario, _, rest = body.partition("[")
    settings = {}
    if rest:
        if not rest.endswith("]"):
            raise ValueError(f"task {name!r}: settings must end with ']'")
        for item in filter(None, rest[:-1].split(",")):
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise ValueError(f"task {name!r}: {item!r} is not key=value")
            settings[key.strip()] = _value(value)
    return scenario.strip(), settings


def _attribute_success(attribute: str) -> Callable:
    def success(scenario) -> torch.Tensor:
        value = getattr(scenario, attribute)
        value = value() if callable(value) else value
        return torch.as_tensor(value).reshape(scenario.world.batch_dim, -1).all(-1)

    return success


_VMAS_TASKS: dict[str, Task] = {}


def vmas_task(name: str) -> Task:
    """A VMAS scenario as a task, from its canonical name (``vmas_task_name``), probed once per process:
    agent count, action size and bounds (VMAS's u_range), observation size, whether it takes n_agents."""
    import warnings
    import difflib

    if name in _VMAS_TASKS:
        return _VMAS_TASKS[name]
    scenario, settings = _parse_vmas_name(name)
    known = sorted(set(vmas.scenarios) | set(vmas.mpe_scenarios) | set(vmas.debug_scenarios))
    if scenario not in known:
        close = difflib.get_close_matches(scenario, known, n=3)
        raise ValueError(f"VMAS has no scenario {scenario!r}" + (f" (did you mean {', '.join(close)}?)" if close
                         else f"; it has {', '.join(known)}"))
    agents, horizon = settings.pop("agents", None), int(settings.pop("horizon", HORIZON))
    success = str(settings.pop("success", "done"))
    if horizon < 1:
        raise ValueError(f"task {name!r}: horizon must be >= 1")
    kwargs = dict(settings)
    probe = {**kwargs, **({"n_agents": int(agents)} if agents is not None else {})}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            env = vmas.make_env(scenario, num_envs=1, continuous_actions=True, seed=0, **probe)
            env.reset()
        except Exception as exc:
            raise ValueError(f"VMAS scenario {scenario} refused {probe or 'its defaults'}: "
                             f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    unused = set()
    for w in caught:
        text = str(w.message)
        if "passed but not used by the scenario" in text:
            unused |= {k for k in probe if repr(k) in text.split("passed")[0]}
    takes_n_agents = agents is not None and "n_agents" not in unused  # else: the scenario's own count
    if unused - {"n_agents"}:
        raise ValueError(f"VMAS scenario {scenario} takes no argument {', '.join(sorted(unused - {'n_agents'}))}")
    n = len(env.agents)
    if agents is not None and n != int(agents):
        raise ValueError(f"VMAS scenario {scenario} makes {n} agents, not {agents}"
                         + ("; it takes no n_agents: leave --agents out" if not takes_n_agents else ""))
    sizes = {env.get_agent_action_size(a) for a in env.agents}
    ranges = {tuple(a.action.u_range_tensor.tolist()) for a in env.agents}
    obs = env.reset()
    if not all(isinstance(o, torch.Tensor) for o in obs) or len({o.shape[-1] for o in obs}) != 1:
        raise ValueError(f"VMAS scenario {scenario}: r2bc's teams need one observation vector of one size per "
                         "agent; this scenario's agents observe differently")
    if len(sizes) != 1 or len(ranges) != 1:
        raise ValueError(f"VMAS scenario {scenario}: its agents have different action sizes or ranges")
    (size,), (high,) = sizes, ranges
    if success == "done":
        succeeded = _success_on_done
    elif success.startswith("attr:") and hasattr(env.scenario, success[5:]):
        succeeded = _attribute_success(success[5:])
    else:
        raise ValueError(f"task {name!r}: success must be done or attr:<an attribute of the scenario>")
    # VMAS loads a scenario from its file without naming a module: look in the file's globals for its heuristic
    module_globals = type(env.scenario).make_world.__globals__
    task = Task(name, scenario, n_agents=n, kwargs=kwargs, horizon=horizon, action_dim=size,
                action_low=tuple(-h for h in high), action_high=tuple(high),
                action_units=tuple(f"action {i} (VMAS units)" for i in range(size)), success=succeeded,
                passes_n_agents=takes_n_agents, has_heuristic="HeuristicPolicy" in module_globals)
    _VMAS_TASKS[name] = task
    return task


def team_variant(name: str) -> Task:
    """A named task with another team size or horizon: ``navigation[agents=6]``, ``balance[agents=4,horizon=150]``
    (the N-scaling study). Everything else stays the named task's."""
    import dataclasses

    base, _, rest = name.partition("[")
    settings = _parse_vmas_name(VMAS_PREFIX + "x[" + rest)[1] if rest else {}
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


def check_device(device: str) -> str:
    """``device`` if torch can run on it here, else a clear error (``cpu``, ``cuda``, ``cuda:1``)."""
    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise ValueError(f"unknown device {device!r}: give cpu, cuda or cuda:<index>") from e
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: this torch ({torch.__version__}) sees no CUDA GPU; install a CUDA "
                             "build of torch on a machine with one, or leave --device at cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif dev.type != "cpu":
        raise ValueError(f"device {device!r}: r2bc runs on cpu or cuda")
    return device


def make_env(task: Task, num_envs: int, device: str = "cpu") -> Environment:
    """One batched VMAS env holding ``num_envs`` episodes of ``task``, simulated on ``device``.

    Actions are clamped to [-1, 1] (VMAS raises on out-of-range actions otherwise). ``max_steps`` is left to
    the rollout loop, which cuts every episode at ``task.horizon`` and masks everything after ``done``.
    The env's initial states are meaningless until ``reset_episodes`` sets them.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    return vmas.make_env(
        task.make_scenario() if task.make_scenario is not None else task.scenario,
        num_envs=num_envs,
        device=device,
        continuous_actions=True,
        clamp_actions=True,
        seed=0,
        **task.scenario_kwargs(),
    )


_OBS_SIZES: dict = {}


def observation_size(task: Task) -> int:
    """The size of each agent's local observation in ``task`` (read from VMAS once per process)."""
    key = (task.scenario, repr(sorted(task.scenario_kwargs().items())))
    if key not in _OBS_SIZES:
        _OBS_SIZES[key] = reset_episodes(make_env(task, 1), [0])[0].shape[-1]
    return _OBS_SIZES[key]


def episode_seed(namespace: int, train_seed: int, episode: int) -> int:
    """The seed of one episode's initial state: a function of (namespace, training seed, episode index) alone."""
    return int(np.random.SeedSequence([namespace, train_seed, episode]).generate_state(1)[0])


def reset_episodes(env: Environment, seeds: list[int] | np.ndarray) -> list[torch.Tensor]:
    """Reset env i to the initial state drawn from ``seeds[i]`` and return the observations.

    VMAS draws initial states from one random state shared by every env in the process (``Environment.
    vmas_random_state``), so a plain ``reset(seed=...)`` makes episode i depend on the batch size and on what
    ran before. Seeding VMAS's random state before each ``reset_at(i)`` makes episode i's initial state depend
    on ``seeds[i]`` alone — in any batch, in any order — which is what lets R2BC run the episodes between two
    policy updates, and several training seeds, as one batch (the same algorithm, not an approximation: the
    episodes between two policy updates are independent given the policies).

    Returns the observations: a list over agents of [num_envs, obs_dim].
    """
    seeds = [int(s) for s in seeds]
    if len(seeds) != env.num_envs:
        raise ValueError(f"got {len(seeds)} seeds for an env of {env.num_envs} episodes")
    state = Environment.vmas_random_state
    saved = list(state)
    # On a GPU VMAS draws initial states from the device's generator, which its random state does not hold: seed
    # that one too (same seeds, other draws than the CPU's, so a GPU run's episodes are other samples of the same
    # distributions), and leave it as it was.
    cuda = torch.device(env.device).type == "cuda"
    with torch.random.fork_rng(devices=[env.device] if cuda else [], enabled=cuda):
        for i, seed in enumerate(seeds):
            state[0] = torch.Generator().manual_seed(seed).get_state()
            state[1] = np.random.RandomState(seed % 2**32).get_state()
            rng = random.Random(seed)
            state[2] = rng.getstate()
            if cuda:
                with torch.cuda.device(env.device):
                    torch.cuda.manual_seed(seed)
            env.reset_at(i, return_observations=False)
    state[:] = saved  # leave VMAS's shared random state as we found it
    obs = env.get_from_scenario(get_observations=True, get_rewards=False, get_infos=False, get_dones=False)[0]
    return [o.cpu() for o in obs]  # r2bc's own tensors (policies, buffers, masks) stay on the CPU
