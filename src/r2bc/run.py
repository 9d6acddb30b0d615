"""One experiment: methods x training seeds on one task, into a run folder that resumes after a kill.

Run folder layout (every file written atomically):
    config.json            schema, the resolved config, the expert used
    reference.json         random and expert returns on the 50 evaluation episodes (the score's 0 and 1)
    <method>/state.pt      the method's state after its last step: policies, buffers, results so far
    <method>/policy.pt     the final policies (r2bc.policies.Team state)
    <method>/buffers.pt    the final per-agent demonstration buffers: {"seed{s}/agent{n}": {"obs", "label"}}
    results.csv            long format: task, method, seed, demos, labelled_steps, return, normalized_score,
                           success, train_loss, test_loss, loss_gap (RESULT_COLUMNS)
Rerunning the same command on the folder continues where it stopped and ends with the results an
uninterrupted run gives; a folder made with different settings is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Optional

import pandas as pd
import torch
from tqdm import tqdm

from r2bc.buffer import Demos
from r2bc.evaluate import Reference, evaluate, reference
from r2bc.experts import expert_path, load_expert
from r2bc.fit import FitSettings
from r2bc.methods import Context, get_method, start
from r2bc.stats import summarize
from r2bc.tasks import get_task, make_env, reset_episodes
from r2bc.timing import timed

RUN_SCHEMA = "r2bc-run/1"
_REFERENCES: dict = {}
RESULT_COLUMNS = ["task", "method", "seed", "demos", "labelled_steps", "return", "normalized_score", "success",
                  "train_loss", "test_loss", "loss_gap"]


@dataclass(frozen=True)
class RunConfig:
    task: str = "navigation"
    methods: tuple = ("r2bc", "jbc", "dec_jbc")
    budget: int = 96
    """Demonstration episodes per training seed (an R2BC episode demonstrates one agent, a JBC one all)."""
    seeds: int = 3
    """Training seeds 0..seeds-1, run as one batch."""
    eval_every: int = 24
    """Demonstrations between two evaluations on the 50 evaluation episodes."""
    k: int = 1
    """R2BC update frequency: every policy is refit after every k-th round."""
    hidden: tuple = (64, 64)
    fit: FitSettings = field(default_factory=FitSettings)
    expert: Optional[str] = None
    """Expert checkpoint (default: the one shipped for the task)."""

    def __post_init__(self):
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "hidden", tuple(self.hidden))
        task = get_task(self.task)
        for m in self.methods:
            get_method(m)
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods listed twice: {list(self.methods)}")
        if self.budget < task.n_agents:
            raise ValueError(f"budget {self.budget} is smaller than one round ({task.n_agents} demonstrations, "
                             f"one per agent of {task.name})")
        if self.seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {self.seeds}")
        if self.eval_every < 1:
            raise ValueError(f"eval_every must be >= 1, got {self.eval_every}")
        if self.k < 1:
            raise ValueError(f"k (update frequency) must be >= 1, got {self.k}")

    def eval_points(self) -> list[int]:
        return sorted(set(range(self.eval_every, self.budget + 1, self.eval_every)) | {self.budget})

    def default_name(self) -> str:
        return f"{self.task}-{'+'.join(self.methods)}-b{self.budget}-s{self.seeds}"

    def to_json(self) -> dict:
        d = asdict(self)
        d["methods"], d["hidden"] = list(self.methods), list(self.hidden)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "RunConfig":
        d = dict(d)
        d["fit"] = FitSettings(**d["fit"])
        return cls(**d)


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _save_json(path: Path, obj) -> None:
    _atomic_write(path, lambda p: p.write_text(json.dumps(obj, indent=2) + "\n"))


def _save_torch(path: Path, obj) -> None:
    _atomic_write(path, lambda p: torch.save(obj, p))


def open_run_folder(config: RunConfig, folder: Path, expert_sha256: str = "") -> None:
    """Create the folder, or check that an existing one belongs to this config (and this expert checkpoint,
    by content). Refuses foreign folders."""
    folder = Path(folder)
    config_file = folder / "config.json"
    if folder.exists() and any(folder.iterdir()) and not config_file.exists():
        raise ValueError(f"{folder} exists but is not an r2bc run folder (no config.json); choose another --out")
    if config_file.exists():
        try:
            saved = json.loads(config_file.read_text())
        except json.JSONDecodeError:
            raise ValueError(f"{config_file} is corrupt (not JSON); move the folder away or choose another --out") from None
        if saved.get("schema") != RUN_SCHEMA:
            raise ValueError(f"{folder} is not an r2bc run folder of schema {RUN_SCHEMA} (found {saved.get('schema')!r})")
        mine = config.to_json()
        diffs = [f"{k}: folder has {saved['config'].get(k)!r}, command line asks {mine[k]!r}"
                 for k in mine if saved["config"].get(k) != mine[k]]
        if diffs:
            raise ValueError(f"run folder {folder} was made with other settings ({'; '.join(diffs)}); "
                             f"use another --out or the same settings")
        if saved.get("expert_sha256", expert_sha256) != expert_sha256:
            raise ValueError(f"run folder {folder} was made with another expert checkpoint (its content changed); "
                             f"use another --out")
        return
    folder.mkdir(parents=True, exist_ok=True)
    _save_json(config_file, {"schema": RUN_SCHEMA, "config": config.to_json(), "expert_sha256": expert_sha256})


def _load_state(path: Path) -> Optional[dict]:
    if not path.exists():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path} is corrupt ({exc.__class__.__name__}); move it away to restart that method") from None


def run_experiment(config: RunConfig, folder: Path, progress: bool = True) -> pd.DataFrame:
    """Run (or resume) every method of ``config`` and return the long results table."""
    folder = Path(folder)
    task = get_task(config.task)
    obs_dim = reset_episodes(make_env(task, 1), [0])[0].shape[-1]
    expert = load_expert(task, config.expert, obs_dim=obs_dim)
    expert_file = Path(config.expert) if config.expert else expert_path(task)
    open_run_folder(config, folder, hashlib.sha256(expert_file.read_bytes()).hexdigest())

    ref_file = folder / "reference.json"
    if ref_file.exists():
        ref = Reference(**json.loads(ref_file.read_text()))
    else:
        key = (task.name, str(config.expert or expert_path(task)))
        if key not in _REFERENCES:  # the same 50 episodes give the same numbers: measure once per process
            _REFERENCES[key] = reference(task, expert)
        ref = _REFERENCES[key]
        _save_json(ref_file, asdict(ref))

    seeds = list(range(config.seeds))
    ctx = Context(task, expert, seeds, obs_dim, budget=config.budget, k=config.k, hidden=config.hidden,
                  fit_settings=config.fit)
    all_rows = []
    for name in config.methods:
        all_rows += _run_method(ctx, config, name, folder / name, ref, progress)
    results = pd.DataFrame(all_rows, columns=RESULT_COLUMNS)
    _atomic_write(folder / "results.csv", lambda p: results.to_csv(p, index=False))
    if progress:
        print(f"\n{task.name}: normalized score (mean ± 99% CI over {config.seeds} training seeds); "
              f"0 = random ({ref.random_return:.3f}), 1 = expert ({ref.expert_return:.3f})")
        print(format_table(results))
        print(f"\nresults: {folder / 'results.csv'}")
    return results


def _run_method(ctx: Context, config: RunConfig, name: str, out: Path, ref: Reference, progress: bool) -> list:
    method = get_method(name)
    out.mkdir(parents=True, exist_ok=True)
    team = ctx.new_team(method.team_kind)
    state = _load_state(out / "state.pt")
    if state is None:
        state = {**start(ctx), "rows": []}
    else:
        team.load_state_dict(state["team"])
    points = config.eval_points()
    bar = tqdm(total=config.budget, initial=state["demos"], desc=f"{ctx.task.name} {name}", unit="demo",
               disable=not progress, leave=True)
    while state["demos"] < config.budget:
        target = next(p for p in points if p > state["demos"])
        before = state["demos"]
        with timed("collection and fitting"):
            state = method.advance(ctx, state, team, target)
        if state["demos"] in points:
            with timed("evaluation"):
                new_rows = _evaluate_rows(ctx, name, team, state, ref)
            state["rows"] = state["rows"] + new_rows
            bar.set_postfix(score=f"{sum(r['normalized_score'] for r in new_rows) / len(new_rows):.2f}")
        state["team"] = team.state_dict()
        _save_torch(out / "state.pt", state)
        bar.update(state["demos"] - before)
    bar.close()
    _save_torch(out / "policy.pt", team.state_dict())
    _save_torch(out / "buffers.pt", _agent_buffers(ctx, state))
    return state["rows"]


def _evaluate_rows(ctx: Context, name: str, team, state: dict, ref: Reference) -> list[dict]:
    """Score the policies on the 50 evaluation episodes, with the paper's loss gap (Fig. 3).

    train_loss: the policies' MSE on their own demonstrations (kept labels); test_loss: their MSE against the
    expert's labels on the states they visit in the evaluation episodes; loss_gap = test_loss - train_loss
    (lower is better: how much worse the policies imitate where they go than where they were taught).
    """
    episodes = evaluate(ctx.task, team.act, groups=len(ctx.seeds), labeller=ctx.expert)
    demos = Demos.from_state_dict(state["buffer"])
    labelled = demos.labelled_steps()
    train_loss = _mse(team.act(demos.obs.flatten(1, 2)), demos.label.flatten(1, 2), demos.keep.flatten(1, 2))
    test_loss = _mse(episodes.action.flatten(1, 2), episodes.label.flatten(1, 2), episodes.keep.flatten(1, 2))
    rows = []
    for i, seed in enumerate(ctx.seeds):
        ret = episodes.returns[i].mean().item()
        rows.append({"task": ctx.task.name, "method": name, "seed": seed, "demos": state["demos"],
                     "labelled_steps": int(labelled[i]), "return": ret,
                     "normalized_score": float(ref.normalize(ret)),
                     "success": episodes.success[i].float().mean().item(),
                     "train_loss": train_loss[i].item(), "test_loss": test_loss[i].item(),
                     "loss_gap": (test_loss[i] - train_loss[i]).item()})
    return rows


def _mse(pred: torch.Tensor, label: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Per-seed mean squared error over kept agent-steps: [S, K, N, A], keep [S, K, N] -> [S]."""
    err = ((pred - label) ** 2).mean(-1) * keep
    return err.sum((1, 2)) / keep.sum((1, 2)).clamp(min=1)


def _agent_buffers(ctx: Context, state: dict) -> dict:
    demos = Demos.from_state_dict(state["buffer"])
    out = {}
    for i, seed in enumerate(ctx.seeds):
        for n in range(ctx.task.n_agents):
            obs, label = demos.agent_buffer(i, n)
            out[f"seed{seed}/agent{n}"] = {"obs": obs, "label": label}
    return {"schema": "r2bc-buffers/1", "buffers": out}


def format_table(results: pd.DataFrame) -> str:
    """Normalized score per demonstrations (rows) and method (columns), as mean ± 99% CI."""
    summary = summarize(results)
    summary["cell"] = [f"{m:6.3f} ± {c:.3f}" if c == c else f"{m:6.3f}" for m, c in zip(summary["mean"], summary["ci"])]
    table = summary.pivot(index="demos", columns="method", values="cell")
    methods = list(dict.fromkeys(results["method"]))
    return table[methods].to_string()
