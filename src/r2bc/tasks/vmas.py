"""Any VMAS scenario as a task: its canonical name, and probing VMAS for what the task needs.

``vmas:<scenario>[agents=4,horizon=100,key=value]`` is all a run folder, a session or an exported contract
stores; ``vmas_task`` rebuilds the task from it, asking VMAS once per process for the agent count, the action
size and bounds (VMAS's u_range), the observation size, whether the scenario takes n_agents and whether it has
a heuristic.
"""

from __future__ import annotations

import difflib
import json
import warnings
from typing import Callable, Optional

import torch
import vmas

from r2bc.tasks.task import HORIZON, Task, success_on_done

VMAS_PREFIX = "vmas:"
VMAS_TASK_HELP = ("vmas:<scenario> takes --agents N, --horizon T and --scenario-arg key=value (or a task file: "
                  '{"scenario": ..., "agents": ..., "horizon": ..., "kwargs": {...}, "success": "done" or '
                  '"attr:<scenario attribute or method giving a bool per env>"})')


def parse_value(text: str):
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
    spelled = horizon is not None and int(horizon) != HORIZON  # the default horizon, spelled out, is the same task
    settings = {**({"agents": agents} if agents is not None else {}), **({"horizon": horizon} if spelled else {}),
                **({"success": success} if success and success != "done" else {}),
                **{k: kwargs[k] for k in sorted(kwargs or {})}}
    inner = ",".join(f"{k}={v}" for k, v in settings.items())
    return f"{VMAS_PREFIX}{scenario}" + (f"[{inner}]" if inner else "")


def task_from_file(path: str) -> str:
    """A task file (JSON) -> the canonical task name."""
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


def parse_vmas_name(name: str) -> tuple[str, dict]:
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
            settings[key.strip()] = parse_value(value)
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
    if name in _VMAS_TASKS:
        return _VMAS_TASKS[name]
    scenario, settings = parse_vmas_name(name)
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
    sizes = [env.get_agent_action_size(a) for a in env.agents]
    highs = [tuple(float(h) for h in a.action.u_range_tensor.tolist()) for a in env.agents]
    obs = env.reset()
    if not all(isinstance(o, torch.Tensor) for o in obs) or len({o.shape[-1] for o in obs}) != 1:
        raise ValueError(f"VMAS scenario {scenario}: r2bc's teams need one observation vector of one size per "
                         "agent; this scenario's agents observe differently")
    size = max(sizes)
    names = lambda n: tuple(f"action {i} (VMAS units)" for i in range(n))
    # agents that differ (diff_drive: 2 actions beside 3) keep their own sizes and bounds, padded to the largest
    mixed = len(set(sizes)) > 1 or len(set(highs)) > 1
    agent_actions = tuple((tuple(-h for h in high), high, names(len(high))) for high in highs) if mixed else ()
    high = tuple(max(h[i] for h in highs if i < len(h)) for i in range(size))  # the widest, where they differ
    # a person drives a differential-drive or bicycle agent forward and turning, any other by its force
    steered = ("DiffDrive", "KinematicBicycle")
    layouts = tuple("forward-turn" if type(a.dynamics).__name__ in steered else "holonomic" for a in env.agents)
    from vmas.simulator.scenario import BaseScenario

    has_success = True
    if success == "done":
        succeeded = success_on_done
        has_success = type(env.scenario).done is not BaseScenario.done  # VMAS's own done() is never true
    elif success.startswith("attr:") and hasattr(env.scenario, success[5:]):
        succeeded = _attribute_success(success[5:])
    else:
        raise ValueError(f"task {name!r}: success must be done or attr:<an attribute of the scenario>")
    # VMAS loads a scenario from its file without naming a module: look in the file's globals for its heuristic
    module_globals = type(env.scenario).make_world.__globals__
    task = Task(name, scenario, n_agents=n, kwargs=kwargs, horizon=horizon, action_dim=size,
                action_low=tuple(-h for h in high), action_high=tuple(high), action_units=names(size),
                agent_actions=agent_actions, controls=layouts[0],
                agent_controls=layouts if len(set(layouts)) > 1 else (), success=succeeded,
                passes_n_agents=takes_n_agents, has_heuristic="HeuristicPolicy" in module_globals,
                has_success=has_success)
    _VMAS_TASKS[name] = task
    return task


