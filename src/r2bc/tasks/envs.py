"""Batched VMAS envs for a task, seeded per episode, and where each episode's initial state comes from."""

from __future__ import annotations

import random

import numpy as np
import torch
import vmas
from vmas.simulator.core import World
from vmas.simulator.environment import Environment

from r2bc.tasks.task import Task

#: Namespaces of initial-state seeds (``episode_seed``): the 50 evaluation episodes, the validation episodes
#: an expert's checkpoints are chosen on, training demonstrations (every method's e-th episode of seed s
#: starts from the same state), the studio's watch-and-intervene episodes, and the held-out evaluation
#: episodes every report scores the final policies on beside the paper's 50.
EVAL_NAMESPACE, VALIDATION_NAMESPACE, TRAIN_NAMESPACE, WATCH_NAMESPACE, HELDOUT_NAMESPACE = 1, 2, 3, 4, 5


def _collides_per_episode(world: World, a, b) -> bool:
    """VMAS's ``World.collides`` without its test over the whole batch.

    VMAS skips a pair of entities in every episode of a batch unless some episode has the two within reach
    (``(distance <= radii).any()``); what it skips is not nothing (contact forces have a soft margin; navigation
    penalizes coming within 0.005 of another agent), so an episode's physics and reward depended on the other
    episodes in its batch (measured: navigation's rewards from step 15, its states from step 43 of 100). Judged
    per episode, an episode's arithmetic depends on itself alone, which is what lets r2bc batch any episodes
    together (r2bc.engine); it costs 10-30% more per VMAS step on the paper's tasks (transport: 75%)."""
    if (not a.collides(b)) or (not b.collides(a)) or a is b:
        return False
    if not a.movable and not a.rotatable and not b.movable and not b.rotatable:
        return False
    return {a.shape.__class__, b.shape.__class__} in world._collidable_pairs


World.collides = _collides_per_episode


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
    env = vmas.make_env(
        task.make_scenario() if task.make_scenario is not None else task.scenario,
        num_envs=num_envs,
        device=device,
        continuous_actions=True,
        clamp_actions=True,
        seed=0,
        **task.scenario_kwargs(),
    )
    env.r2bc_task = task  # what reset_episodes needs to check that copying an episode is exact
    return env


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

    A seed that comes back in the same batch (the 50 evaluation episodes of every method and training seed in a
    lockstep batch) is reset once and copied: a VMAS ``reset_at`` costs about a millisecond, and some scenarios'
    (balance) grow with the batch.

    Returns the observations: a list over agents of [num_envs, obs_dim].
    """
    seeds = [int(s) for s in seeds]
    if len(seeds) != env.num_envs:
        raise ValueError(f"got {len(seeds)} seeds for an env of {env.num_envs} episodes")
    first: dict[int, int] = {}
    for i, seed in enumerate(seeds):
        first.setdefault(seed, i)
    _reset_each(env, [(i, seed) for seed, i in first.items()])
    copies = [(i, first[seed]) for i, seed in enumerate(seeds) if first[seed] != i]
    if copies and not _copies_are_exact(env):  # some per-episode state lies where the copy does not reach
        _reset_each(env, [(i, seeds[i]) for i, _ in copies])
        copies = []
    if copies:
        dst, src = (torch.tensor(x, device=env.device) for x in zip(*copies))
        for tensor in _episode_tensors(env):
            tensor[dst] = tensor[src]
    _settle_joints(env)
    obs = env.get_from_scenario(get_observations=True, get_rewards=False, get_infos=False, get_dones=False)[0]
    return [o.cpu() for o in obs]  # r2bc's own tensors (policies, buffers, masks) stay on the CPU


def _settle_joints(env: Environment) -> None:
    """Recompute every joint once, after all of a batch's resets. A VMAS joint recomputes its landmark's pose in
    every episode whenever one of its entities is placed (``Joint.notify``, over the whole batch), so a reset
    episode kept the pose its own reset drew only until a later episode's reset recomputed it, rounded otherwise
    (buzz wire: row 1 of seeds [11, 22] differed from row 1 of [11, 22, 33] by 5e-8 in its joints' rotation,
    then in its trajectory). Recomputed here, each episode's joints are a function of its own entities."""
    seen: set[int] = set()
    for entity in env.world.entities:
        for observer in getattr(entity, "_observers", ()):
            if id(observer) not in seen:
                seen.add(id(observer))
                observer.notify(entity)


def _reset_each(env: Environment, resets: list[tuple[int, int]]) -> None:
    """Reset env i from ``seed`` alone for each (i, seed) (reset_episodes), leaving every random state as it
    was. On the CPU this is what ``_reset_one`` does for each, bitwise, at 0.6 of its cost: VMAS's ``reset_at``
    swaps the process's three random states for its own and back around every call (``local_seed``), and
    building each seed's states as objects to swap in costs as much again; here the generators are seeded in
    place and the process's states put back once."""
    if torch.device(env.device).type == "cuda":
        for i, seed in resets:
            _reset_one(env, i, seed)
        return
    torch_state, np_state, py_state = torch.random.get_rng_state(), np.random.get_state(), random.getstate()
    try:
        for i, seed in resets:
            torch.default_generator.manual_seed(seed)
            np.random.seed(seed % 2**32)
            random.seed(seed)
            env._reset_at(i, return_observations=False)  # reset_at without its local_seed
    finally:
        torch.random.set_rng_state(torch_state)
        np.random.set_state(np_state)
        random.setstate(py_state)


def _reset_one(env: Environment, i: int, seed: int) -> None:
    """Reset env i from ``seed`` alone (reset_episodes), leaving VMAS's shared random state as it was."""
    state = Environment.vmas_random_state
    saved = list(state)
    # On a GPU VMAS draws initial states from the device's generator, which its random state does not hold: seed
    # that one too (same seeds, other draws than the CPU's, so a GPU run's episodes are other samples of the same
    # distributions), and leave it as it was.
    cuda = torch.device(env.device).type == "cuda"
    with torch.random.fork_rng(devices=[env.device] if cuda else [], enabled=cuda):
        state[0] = torch.Generator().manual_seed(seed).get_state()
        state[1] = np.random.RandomState(seed % 2**32).get_state()
        state[2] = random.Random(seed).getstate()
        if cuda:
            with torch.cuda.device(env.device):
                torch.cuda.manual_seed(seed)
        env.reset_at(i, return_observations=False)
    state[:] = saved


_EXACT_COPIES: dict = {}


def _copies_are_exact(env: Environment) -> bool:
    """Whether copying an episode's tensors (``_episode_tensors``) copies the episode, for this env's scenario:
    checked once per scenario and process on a batch of two episodes from one seed, one reset and one copied,
    stepped 100 times with the same random actions (buzz wire's failed until ``_episode_tensors`` found its ball
    and joint landmarks). Where it is not exact, every episode is reset on its own."""
    task = getattr(env, "r2bc_task", None)
    if task is None:  # an env make_env did not make: nothing to check the copy against
        return False
    key = (task.name, str(env.device))
    if key not in _EXACT_COPIES:
        probe = make_env(task, 2, env.device)
        _reset_one(probe, 0, 12345)
        _reset_one(probe, 1, 54321)
        for tensor in _episode_tensors(probe):
            tensor[1] = tensor[0]
        g, exact = torch.Generator().manual_seed(0), True
        for _ in range(100):
            actions = [torch.rand(1, probe.get_agent_action_size(a), generator=g).expand(2, -1) * 2 - 1
                       for a in probe.agents]
            obs, rews, _, _ = probe.step([a.to(env.device) for a in actions])
            if not all(torch.equal(o[0], o[1]) for o in obs) or not all(torch.equal(r.reshape(2, -1)[0],
                                                                                  r.reshape(2, -1)[1]) for r in rews):
                exact = False
                break
        _EXACT_COPIES[key] = exact
    return _EXACT_COPIES[key]


def _episode_tensors(env: Environment) -> list[torch.Tensor]:
    """Every tensor of the env, its scenario, world, entities, joints and sensors that holds one row per episode:
    the whole state an episode's future depends on (VMAS keeps no other per-episode state).

    Breadth first, every object once: a depth-first walk with a depth limit reached buzz wire's ball and joint
    landmarks first through a joint deep below an agent, stopped there, and then skipped them where the world
    lists them, so their rows were never copied (its copies diverged at the first step)."""
    from collections import deque

    from vmas.simulator.scenario import BaseScenario

    B, seen, found, queue = env.num_envs, {id(env)}, [], deque([env])
    while queue:
        obj = queue.popleft()
        if isinstance(obj, torch.Tensor):
            # (a tensor expanded along the batch holds one row for every episode: nothing of any episode's own)
            if obj.dim() >= 1 and obj.shape[0] == B and (B == 1 or obj.stride(0) != 0):
                found.append(obj)
            continue
        if isinstance(obj, (list, tuple, set, frozenset)):
            items = obj
        elif isinstance(obj, dict):
            items = obj.values()
        elif hasattr(obj, "__dict__") and (type(obj).__module__.startswith(("vmas", "r2bc"))
                                           or isinstance(obj, BaseScenario)):
            items = vars(obj).values()
        else:
            continue
        for item in items:
            if id(item) not in seen:
                seen.add(id(item))
                queue.append(item)
    return found
