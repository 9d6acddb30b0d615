"""Train a synthetic expert with BenchMARL's MAPPO on the true reward, as the paper does (section V-C).

BenchMARL is imported only here, so using the shipped experts needs torch alone. Training checkpoints through
BenchMARL (``--resume`` continues from the latest one); every ``eval_every`` iterations the actor is exported
to plain torch and scored on validation episodes (kept apart from the 50 evaluation episodes), and the best
actor so far is written to the output checkpoint with a JSON card beside it.

What MAPPO leaves open is tuned for a 2-core CPU: 6000 frames per iteration from 60 envs, 10 epochs of 6
minibatches of 1000 (60 gradient steps instead of BenchMARL's 675, which cost about 4x more per frame here for
no better navigation return), lr 3e-4, an MLP of 256x256 Tanh for actor and critic.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.environments.vmas.common import VmasClass
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torch import nn

from r2bc.collect import Roles, collect
from r2bc.demonstrators import HeuristicDemonstrator
from r2bc.evaluate import evaluate, reference
from r2bc.experts import Expert, expert_path, load_expert
from r2bc.experts.settings import MappoSettings
from r2bc.storage.files import write_json, write_text
from r2bc.tasks import VALIDATION_NAMESPACE, Task, episode_seed, get_task, make_env, task_slug


class Validate(Callback):
    """Every ``eval_every`` iterations: export the actor, score it on the validation episodes, keep the best.

    Module-level and holding plain values only, because BenchMARL pickles its callbacks.
    """

    def __init__(self, task_name: str, settings: MappoSettings, out: Path, work_dir: Path, resume: bool):
        super().__init__()
        self.task_name, self.settings, self.out = task_name, settings, Path(out)
        self.state_file = Path(work_dir) / "best.json"
        self.history_file = Path(work_dir) / "validation.csv"
        self.best = {"validation_return": None, "train_seconds_total": 0.0}
        if resume and self.state_file.exists():
            self.best = json.loads(self.state_file.read_text())
        if not resume or not self.history_file.exists():
            write_text(self.history_file, "frames,seconds,validation_return,validation_success,sampled_return\n")
        self.elapsed_before = self.best.get("train_seconds_total", 0.0)
        self.started = time.time()

    def on_train_end(self, training_td, group):
        experiment, settings, task = self.experiment, self.settings, get_task(self.task_name)
        iteration = experiment.n_iters_performed + 1
        frames = experiment.total_frames
        if iteration % settings.eval_every and frames < settings.frames:
            return
        expert = export_actor(experiment, task, settings.hidden)
        episodes = evaluate(task, expert, namespace=VALIDATION_NAMESPACE)
        ret, succ = episodes.returns.mean().item(), episodes.success.float().mean().item()
        # the policy MAPPO itself trains with (its noise on): a deterministic return far below it means the
        # policy works through its noise, and the mean action r2bc keeps does not do what MAPPO learned
        noisy = evaluate(task, expert.sampled(torch.Generator().manual_seed(frames)), namespace=VALIDATION_NAMESPACE)
        sampled = noisy.returns.mean().item()
        seconds = self.elapsed_before + time.time() - self.started
        with self.history_file.open("a") as f:
            f.write(f"{frames},{seconds:.1f},{ret:.4f},{succ:.3f},{sampled:.4f}\n")
        print(f"\n[{task.name}] frames {frames} ({seconds:.0f} s): validation return {ret:.3f}, success {succ:.0%} "
              f"(with MAPPO's exploration noise: {sampled:.3f})", flush=True)
        if self.best["validation_return"] is None or ret > self.best["validation_return"]:
            self.best.update(validation_return=ret, validation_success=succ, frames=frames, train_seconds=seconds,
                             validation_sampled_return=sampled)
            expert.info = {"frames": frames, "validation_return": ret}
            expert.save(self.out, task)
        self.best.update(total_frames=frames, train_seconds_total=seconds)
        write_json(self.state_file, self.best)
        if self.best["frames"] == frames:  # keep the card true to the checkpoint beside it at every moment
            write_card(task, self.out, settings, self.best)


class _OwnScenario(VmasClass):
    """A BenchMARL VMAS task for a task BenchMARL's enum has no config for: r2bc's own scenarios (the robot
    tasks: VMAS and TorchRL's VmasEnv take a scenario instance) and ``vmas:<scenario>`` tasks (by name, with
    exactly the task's kwargs)."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        import copy

        from torchrl.envs.libs.vmas import VmasEnv

        config = copy.deepcopy(self.config)
        task = get_task(self.name)
        scenario = task.make_scenario if task.make_scenario is not None else (lambda: task.scenario)
        return lambda: VmasEnv(scenario=scenario(), num_envs=num_envs, continuous_actions=continuous_actions,
                               seed=seed, device=device, categorical_actions=True, clamp_actions=True, **config)

    @staticmethod
    def env_name() -> str:
        return "vmas"


def _task_config(task: Task):
    if task.make_scenario is not None or task.name.startswith("vmas:"):
        return _OwnScenario(task.name, {**task.scenario_kwargs(), "max_steps": task.horizon})
    bm_task = VmasTask[task.scenario.upper()].get_from_yaml()
    bm_task.config.update(task.scenario_kwargs())
    bm_task.config["max_steps"] = task.horizon
    return bm_task


def _pretrain_on_heuristic(task: Task, hidden, gain: float = 1.0, steps: int = 3000, episodes: int = 120) -> Expert:
    """Clone VMAS's heuristic into an ``Expert`` network: noisy heuristic rollouts, clean heuristic labels."""
    heuristic = HeuristicDemonstrator(task)
    vmas_heuristic = heuristic.policy
    heuristic.policy = lambda o: (gain * vmas_heuristic(o)).clamp(-1, 1)
    noise = torch.Generator().manual_seed(0)
    shape = (1, episodes, task.n_agents, task.action_dim)
    # drawn step by step, in the order the shipped transport expert's clone drew them; scaled to each action
    # element's half-range (1 for the paper's tasks)
    half = (torch.tensor(task.action_high) - torch.tensor(task.action_low)) / 2
    perturb = torch.stack([0.3 * torch.randn(shape, generator=noise) for _ in range(task.horizon)], dim=2)
    perturb = perturb if task.unit_bounds else perturb * half
    seeds = torch.tensor([[episode_seed(99, 0, e) for e in range(episodes)]])
    batch = collect(task, seeds, Roles(heuristic, perturb=perturb, relabel=True))
    x, y = batch.obs[batch.keep], task.to_unit(batch.label[batch.keep]).clamp(-0.97, 0.97)
    expert = Expert(x.shape[-1], task.action_dim, list(hidden), action_low=task.action_low, action_high=task.action_high)
    opt = torch.optim.Adam(expert.net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(steps):
        idx = torch.randint(len(x), (512,), generator=g)
        loss = ((torch.tanh(expert.net(x[idx])[..., : task.action_dim]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    print(f"[{task.name}] heuristic cloned: MSE {loss.item():.4f} on {len(x)} steps", flush=True)
    return expert


def _load_actor(experiment, task: Task, expert: Expert, init_std: float = 0.4) -> None:
    """Copy ``expert``'s weights into BenchMARL's shared actor (the inverse of ``export_actor``), with the
    Gaussian's scale outputs set to a constant ``init_std`` so that exploration starts near the clone."""
    if expert.groups is not None or list(experiment.group_map) != ["agents"]:
        raise ValueError("starting MAPPO from a network (--init-from, --init-from-heuristic) needs agents that are "
                         "all alike; this task's differ")
    params = _actor_params(experiment, "agents")
    layer_ids = sorted({int(k.split(".")[0]) for k in params.keys()})
    linears = [m for m in expert.net if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for linear, i in zip(linears, layer_ids):
            w, b = params[f"{i}.weight"], params[f"{i}.bias"]
            w.copy_(linear.weight.reshape(w.shape))
            b.copy_(linear.bias.reshape(b.shape))
    set_exploration(experiment, task, init_std)


def _actor_params(experiment, group: str):
    """The parameters of one BenchMARL group's shared actor, keyed "<layer index>.weight" / ".bias"."""
    mlp = experiment.group_policies[group].module[0][0].mlp  # ProbabilisticActor > TensorDictSequential(actor,
    return mlp.params.flatten_keys(".")                       # extractor) > Mlp > MultiAgentMLP


def _groups(experiment, task: Task) -> list[tuple[str, list[int]]]:
    """BenchMARL's agent groups (one per kind of agent, by the agents' names), as r2bc's agent indices."""
    order = [agent.name for agent in make_env(task, 1).agents]
    return [(group, [order.index(name) for name in names]) for group, names in experiment.group_map.items()]


def set_exploration(experiment, task: Task, std: float) -> None:
    """Make every group's shared actor's Gaussian scale the constant ``std`` (pre-tanh) for every observation."""
    # BenchMARL's biased_softplus_1.0: scale = softplus(x + softplus^-1(1)); solve for x giving std.
    inv = lambda v: math.log(math.expm1(v))
    for group, agents in _groups(experiment, task):
        size = task.action_sizes[agents[0]]
        params = _actor_params(experiment, group)
        last = max({int(k.split(".")[0]) for k in params.keys()})
        with torch.no_grad():
            w, b = params[f"{last}.weight"], params[f"{last}.bias"]
            w.view(-1, w.shape[-1])[size:] = 0.0
            b.view(-1)[size:] = inv(std) - inv(1.0)


def export_actor(experiment, task: Task, hidden) -> Expert:
    """Copy BenchMARL's shared MAPPO actor (one per group where the agents differ) into a plain torch ``Expert``."""
    groups = _groups(experiment, task)
    specs = None
    if task.mixed_actions:
        bounds = task.bounds
        specs = [{"agents": agents, "low": bounds.low[agents[0], : task.action_sizes[agents[0]]].tolist(),
                  "high": bounds.high[agents[0], : task.action_sizes[agents[0]]].tolist()} for _, agents in groups]
    elif len(groups) != 1:
        raise ValueError(f"BenchMARL made {len(groups)} groups of agents that are all alike: {groups}")
    first = _actor_params(experiment, groups[0][0])
    obs_dim = first[f"{min(int(k.split('.')[0]) for k in first.keys())}.weight"].shape[-1]
    expert = Expert(obs_dim, task.action_dim, list(hidden), action_low=task.action_low, action_high=task.action_high,
                    groups=specs)
    for (group, _), net in zip(groups, expert.nets):
        params = _actor_params(experiment, group)
        layer_ids = sorted({int(k.split(".")[0]) for k in params.keys()})
        linears = [m for m in net if isinstance(m, nn.Linear)]
        if len(linears) != len(layer_ids):
            raise ValueError(f"actor has {len(layer_ids)} linear layers, expected {len(linears)} for hidden={hidden}")
        with torch.no_grad():
            for linear, i in zip(linears, layer_ids):
                linear.weight.copy_(params[f"{i}.weight"].reshape(linear.weight.shape))
                linear.bias.copy_(params[f"{i}.bias"].reshape(linear.bias.shape))
    return expert


def build_experiment(task: Task, settings: MappoSettings, work_dir: Path, callbacks: list,
                     restore_file: Optional[str] = None, device: str = "cpu"):
    """A BenchMARL MAPPO experiment on ``task`` with r2bc's settings (see the module docstring), collecting and
    training on ``device``."""
    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = device
    config.lr = settings.lr
    config.gamma = settings.gamma
    config.max_n_frames = settings.frames
    config.on_policy_collected_frames_per_batch = settings.frames_per_iter
    config.on_policy_n_envs_per_worker = settings.n_envs
    config.on_policy_n_minibatch_iters = settings.epochs
    config.on_policy_minibatch_size = settings.minibatch_size
    config.evaluation = False  # we score on our own validation episodes in the callback
    config.render = False  # the PyPI torchvision wheel cannot import on this CPU, and videos need it
    config.loggers = ["csv"]
    config.create_json = False
    config.save_folder = str(work_dir)
    config.checkpoint_interval = settings.frames_per_iter * settings.eval_every
    config.keep_checkpoints_num = 1
    config.checkpoint_at_end = True
    config.restore_file = restore_file

    algorithm = MappoConfig.get_from_yaml()
    algorithm.entropy_coef = settings.entropy_coef
    algorithm.lmbda = settings.lmbda
    model = MlpConfig(num_cells=list(settings.hidden), activation_class=nn.Tanh, layer_class=nn.Linear)
    return Experiment(task=_task_config(task), algorithm_config=algorithm, model_config=model,
                      critic_model_config=model, seed=settings.seed, config=config, callbacks=callbacks)


def train_expert(
    task: Task,
    settings: MappoSettings,
    out: Optional[Path] = None,
    work_dir: Optional[Path] = None,
    resume: bool = False,
    device: str = "cpu",
) -> dict:
    """Train MAPPO on ``task`` (on ``device``) and write the best exported actor to ``out``; returns its card.
    The validation episodes and the exported actor run on the CPU."""
    out = Path(out) if out is not None else expert_path(task)
    work_dir = Path(work_dir) if work_dir is not None else Path("expert_runs") / task_slug(task)
    work_dir.mkdir(parents=True, exist_ok=True)
    restore_file = None
    earlier = sorted(work_dir.glob("*/checkpoints/checkpoint_*.pt")) + [p for p in (work_dir / "best.json",
                                                                                     work_dir / "validation.csv")
                                                                        if p.exists()]
    if earlier and not resume:  # a plain rerun would rewrite validation.csv and the best checkpoint
        raise ValueError(f"{work_dir} holds a training already ({earlier[0].relative_to(work_dir)}): add --resume "
                         f"to continue it, or give another --work-dir to start over")
    if resume:
        checkpoints = sorted(work_dir.glob("*/checkpoints/checkpoint_*.pt"), key=lambda p: int(p.stem.split("_")[-1]))
        if checkpoints:
            restore_file = str(checkpoints[-1])
            print(f"resuming from {restore_file}")
    validate = Validate(task.name, settings, out, work_dir, resume)
    experiment = build_experiment(task, settings, work_dir, [validate], restore_file, device)
    if restore_file is None and (settings.init_from_heuristic or settings.init_from):
        if settings.init_from:
            start = load_expert(task, Path(settings.init_from))
        else:
            start = _pretrain_on_heuristic(task, settings.hidden, settings.heuristic_gain)
        _load_actor(experiment, task, start, settings.init_std)
        experiment.collector.update_policy_weights_()
    elif restore_file is None and settings.start_std is not None:
        set_exploration(experiment, task, settings.start_std)
        experiment.collector.update_policy_weights_()
    experiment.run()
    return write_card(task, out, settings, validate.best)


def _machine() -> str:
    """What the card's times were measured on: the CPU cores, and the GPU where torch sees one."""
    cpu = f"{os.cpu_count()}-core CPU"
    return f"{cpu}, {torch.cuda.get_device_name()}" if torch.cuda.is_available() else cpu


def _heuristic_return(task: Task):
    """VMAS's (or r2bc's robot) heuristic on the evaluation episodes, where the task has one."""
    from r2bc.evaluate import evaluate
    from r2bc.tasks.heuristics import heuristic_actor

    actor = heuristic_actor(task)
    return None if actor is None else evaluate(task, actor).returns.mean().item()


def write_card(task: Task, out: Path, settings: MappoSettings, best: dict) -> dict:
    """Measure the saved expert on the 50 evaluation episodes and write its card beside it."""
    expert = load_expert(task, out)
    ref = reference(task, expert)
    card = {
        "task": task.name,
        "trainer": "BenchMARL 1.5.2 MAPPO (shared actor over local observations, centralized critic)",
        "settings": asdict(settings),
        "scenario_kwargs": task.scenario_kwargs(),
        "horizon": task.horizon,
        "best_at_frames": best.get("frames"),
        "trained_frames": best.get("total_frames"),
        "train_seconds_to_best": round(best.get("train_seconds", 0.0), 1),
        "train_seconds_total": round(best.get("train_seconds_total", 0.0), 1),
        "validation_return": best.get("validation_return"),
        "validation_sampled_return": best.get("validation_sampled_return"),
        "eval_return": ref.expert_return,
        "eval_success": ref.expert_success,
        "random_return": ref.random_return,
        "random_success": ref.random_success,
        "still_return": ref.still_return,
        "heuristic_return": _heuristic_return(task),
        "weak": ref.weak_expert(),
        "machine": _machine(),
    }
    if settings.init_from:  # the training this one continued: its card's record travels with the new card
        start_card = Path(settings.init_from).with_suffix(".json")
        card["started_from"] = json.loads(start_card.read_text()) if start_card.exists() else settings.init_from
    write_json(out.with_suffix(".json"), card)
    return card
