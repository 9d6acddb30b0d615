"""Synthetic experts: MAPPO actors trained with BenchMARL, exported to plain torch so they run without it.

The shipped checkpoints live in ``r2bc/experts/checkpoints/<task>.pt`` with a ``<task>.json`` card beside each
(how it was trained, for how long, and its measured returns). Loading one needs torch only.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import torch
from torch import nn

from r2bc.scaling import Bounds
from r2bc.storage.files import save_torch
from r2bc.tasks import TASKS, Task, task_slug

EXPERT_SCHEMA = "r2bc-expert/1"
CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"


class Expert(nn.Module):
    """A MAPPO actor with its mean action: obs [..., O] -> tanh(loc) [..., A], scaled to the task's bounds.

    One network shared by every agent (BenchMARL's share_policy_params), each agent acting on its own local
    observation — the paper's decentralized oracle. Deterministic: it returns the mean of its TanhNormal.
    As a demonstrator (r2bc.demonstrators.ExpertDemonstrator) it can label any state, which DAgger and DART need.

    Agents that differ (VMAS's diff_drive) are as many BenchMARL groups, each with its own shared actor:
    ``groups`` lists them, ``{"agents": [indices], "low": [...], "high": [...]}`` with one bound per action of
    the group's agents, and the expert then acts on team observations [..., N, O] -> padded actions [..., N, A].
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: list[int], info: Optional[dict] = None,
                 action_low: Optional[tuple] = None, action_high: Optional[tuple] = None,
                 groups: Optional[list[dict]] = None):
        super().__init__()
        # BenchMARL's TanhNormal maps tanh(loc) from [-1, 1] onto the action spec's bounds the same way
        self.action_low = tuple(action_low) if action_low is not None else (-1.0,) * action_dim
        self.action_high = tuple(action_high) if action_high is not None else (1.0,) * action_dim
        self.groups = [{"agents": [int(a) for a in g["agents"]], "low": [float(v) for v in g["low"]],
                        "high": [float(v) for v in g["high"]]} for g in groups] if groups else None
        specs = self.groups or [{"low": self.action_low, "high": self.action_high}]
        self.group_bounds = [Bounds(torch.tensor(g["low"]), torch.tensor(g["high"])) for g in specs]
        self.bounds = self.group_bounds[0]
        self.nets = nn.ModuleList(_mlp(obs_dim, len(g["low"]), hidden) for g in specs)
        self.obs_dim, self.action_dim, self.hidden = obs_dim, action_dim, list(hidden)
        self.info = dict(info or {})

    @property
    def net(self) -> nn.Sequential:
        """The shared actor (of the first group, where the agents differ)."""
        return self.nets[0]

    def _act(self, obs: torch.Tensor, unit, run=nn.Sequential.__call__) -> torch.Tensor:
        """Each group's network on its agents' observations; ``unit(out, size)`` picks the action in [-1, 1],
        ``run(net, x)`` applies a network."""
        if self.groups is None:
            return self.bounds.from_unit(unit(run(self.net, obs), self.action_dim))
        action = obs.new_zeros(*obs.shape[:-1], self.action_dim)
        for group, net, bounds in zip(self.groups, self.nets, self.group_bounds):
            agents, size = group["agents"], len(group["low"])
            action[..., agents, :size] = bounds.from_unit(unit(run(net, obs[..., agents, :]), size))
        return action

    @torch.no_grad()
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action: ``per_group`` with all of obs one group."""
        return self._act(obs, _deterministic, _as_one_group)

    @torch.no_grad()
    def per_group(self, obs: torch.Tensor) -> torch.Tensor:
        """``forward`` on obs [S, ...], each leading group's rows a matmul of their own: a matmul's rows depend
        on how many rows it has (MKL picks its kernel by shape), so a training seed's labels would otherwise
        depend on how many seeds and methods share its batch. Bitwise ``forward`` of each group alone, in one
        batched call (a loop over the groups costs 2.5x as much at a lockstep round's sizes)."""
        return self._act(obs, _deterministic, _groupwise)

    @torch.no_grad()
    def sampled(self, generator: torch.Generator):
        """The stochastic policy MAPPO trains and collects with: tanh(loc + scale * noise), scale from BenchMARL's
        biased_softplus_1.0, onto the bounds. An actor (obs -> actions) drawing from ``generator``. Beside the
        deterministic action it tells whether a policy works only through its noise."""
        def unit(out: torch.Tensor, size: int) -> torch.Tensor:
            loc, pre = out[..., :size], out[..., size:]
            scale = torch.nn.functional.softplus(pre + math.log(math.expm1(1.0)))
            return torch.tanh(loc + scale * torch.randn(loc.shape, generator=generator))

        return lambda obs: self._act(obs, unit)

    def save(self, path: Path, task: Task) -> None:
        payload = {
            "schema": EXPERT_SCHEMA,
            "task": task.name,
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "hidden": self.hidden,
            "action_low": list(self.action_low),
            "action_high": list(self.action_high),
            "state_dict": self.net.state_dict(),
            "info": self.info,
        }
        if self.groups is not None:
            payload["groups"] = [{**g, "state_dict": net.state_dict()} for g, net in zip(self.groups, self.nets)]
        save_torch(path, payload)


def _deterministic(out: torch.Tensor, size: int) -> torch.Tensor:
    return torch.tanh(out[..., :size])


_MIN_ROWS = 4


def _groupwise(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net`` on x [S, ..., in] as S matmuls of one shape in one call per layer (``Expert.per_group``).

    The weights go in as [in, out] matrices of their own: with torch.nn.Linear's [out, in] read transposed, MKL's
    kernels for a few rows (a round of one episode per seed gives 3) round by where the observations start in
    memory (on an AMD EPYC: one of every 4 float offsets gave the aligned result), so a seed's labels depended
    on the requests beside it in the VMAS batch; read as [in, out], no offset changed a bit. And a group of
    fewer than ``_MIN_ROWS`` rows is padded to that many: MKL's kernels for 1 to 3 rows round otherwise than its
    general one, so one episode's labels (a live session's) would differ from the same episode's in a batch."""
    S = x.shape[0]
    y = x.reshape(S, -1, x.shape[-1])
    rows = y.shape[1]
    if rows < _MIN_ROWS:
        y = torch.cat([y, y.new_zeros(S, _MIN_ROWS - rows, y.shape[-1])], 1)
    for layer in net:
        if isinstance(layer, nn.Linear):
            y = torch.baddbmm(layer.bias.expand(S, 1, -1), y, _in_out(layer).expand(S, -1, -1))
        else:
            y = layer(y)
    return y[:, :rows].reshape(*x.shape[:-1], y.shape[-1])


def _as_one_group(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    return _groupwise(net, x[None])[0]


def _in_out(layer: nn.Linear) -> torch.Tensor:
    """The layer's weight as an [in, out] matrix of its own, kept until the weight changes (its transposed copy
    at every call cost 4% of a lockstep round's collection)."""
    key = (layer.weight.data_ptr(), layer.weight._version)
    kept = layer.__dict__.get("_r2bc_in_out")
    if kept is None or kept[0] != key:
        kept = (key, layer.weight.detach().t().contiguous())
        layer.__dict__["_r2bc_in_out"] = kept
    return kept[1]


def _mlp(obs_dim: int, action_dim: int, hidden: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, 2 * action_dim))  # loc and scale of the Gaussian, as BenchMARL emits them
    return nn.Sequential(*layers)


#: Where ``r2bc expert train`` writes, and every command looks, for the expert of a task r2bc ships none for
#: (a ``vmas:`` task): relative to the working directory.
LOCAL_EXPERTS = Path("experts")


def expert_path(task: Task) -> Path:
    """The shipped checkpoint of a named task; for any other task, ``experts/<task>.pt`` here."""
    if task.name in TASKS:
        return CHECKPOINT_DIR / f"{task.name}.pt"
    return LOCAL_EXPERTS / f"{task_slug(task)}.pt"


def load_expert(task: Task, path: Optional[Path] = None, obs_dim: Optional[int] = None) -> Expert:
    """Load the expert for ``task`` (the shipped one unless ``path`` is given).

    Refuses, with a one-line message, a file that is not an r2bc expert, one trained for another task, or one
    whose observation or action size does not match the task (``obs_dim``, when given, is the task's).
    """
    path = Path(path) if path is not None else expert_path(task)
    if not path.exists():
        raise FileNotFoundError(f"no expert for {task.name} at {path}: train one with `r2bc expert train --task "
                                f"'{task.name}'` (it writes {expert_path(task)}), or give --expert PATH")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(f"{path} is not a readable r2bc expert checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(payload, dict) or payload.get("schema") != EXPERT_SCHEMA:
        raise ValueError(f"{path} is not an r2bc expert checkpoint (expected schema {EXPERT_SCHEMA!r})")
    if obs_dim is not None and payload["obs_dim"] != obs_dim:
        raise ValueError(
            f"expert {path} takes observations of size {payload['obs_dim']}, but task {task.name!r} has {obs_dim}"
        )
    if payload["action_dim"] != task.action_dim:
        raise ValueError(
            f"expert {path} outputs actions of size {payload['action_dim']}, but task {task.name!r} takes {task.action_dim}"
        )
    groups = payload.get("groups")
    if bool(groups) != task.mixed_actions or (groups and [len(g["low"]) for g in groups for _ in g["agents"]]
                                              != [task.action_sizes[a] for g in groups for a in g["agents"]]):
        raise ValueError(f"expert {path} was trained for agents whose actions "
                         f"{'differ' if groups else 'are all alike'}; task {task.name!r}'s "
                         f"{'differ' if task.mixed_actions else 'are all alike'}")
    expert = Expert(payload["obs_dim"], payload["action_dim"], payload["hidden"], payload.get("info"),
                    payload.get("action_low", task.action_low), payload.get("action_high", task.action_high), groups)
    for net, state in zip(expert.nets, [g["state_dict"] for g in groups] if groups else [payload["state_dict"]]):
        net.load_state_dict(state)
    expert.eval()
    return expert


def expert_card(task: Task, path: Optional[Path] = None) -> dict:
    """The JSON card beside an expert checkpoint (default: the task's; training settings and measured returns)."""
    card = Path(path if path is not None else expert_path(task)).with_suffix(".json")
    return json.loads(card.read_text()) if card.exists() else {}
