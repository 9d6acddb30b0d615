"""Learned policies: many small MLPs evaluated as one batched module.

Every training seed has its own policies, and in the decentralized methods every agent has its own network
(paper section IV: pi_i over agent i's local observation). All of them live in one ``EnsembleMLP`` whose leading
dimension indexes the models, so acting and fitting for every seed and agent is one batched matmul
(measured on a 2-core CPU: a baddbmm ensemble trained 10 small MLPs 1.8x faster than one after another, and
faster than torch.func's vmap).

A ``Team`` maps the batch layout of r2bc.collect (obs [S, M, N, O]) onto the models:
    decentralized: model (s, n) = seed s, agent n, input o_n             -> a_n        (S*N models)
    joint:         model s      = seed s, input (o_1, ..., o_N) joined   -> (a_1..a_N)  (S models)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from r2bc import __version__
from r2bc.scaling import Bounds
from r2bc.storage.files import save_torch
from r2bc.tasks import Task, observation_size

DECENTRALIZED, JOINT = "decentralized", "joint"
KINDS = (DECENTRALIZED, JOINT)
HIDDEN = (64, 64)
"""The networks' hidden sizes unless a command says otherwise (``--hidden``)."""


def _relu(x: torch.Tensor) -> torch.Tensor:
    """ReLU. Under torch's scalar CPU kernels (the batch-invariant ones r2bc chooses, r2bc/__init__.py) the
    hidden layers' ReLU took more of a fit than its matmuls; numpy's SIMD loops, which torch's choice does not
    reach, compute it 6x faster (forward and backward 2.8x). A maximum and a multiply by a mask are exact in
    any kernel, so the values and gradients are torch.relu's, bitwise, in any batch."""
    if _SCALAR_KERNELS and x.device.type == "cpu" and x.is_contiguous():
        return _NumpyRelu.apply(x)
    return torch.relu(x)


class _NumpyRelu(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = torch.empty_like(x)
        np.maximum(x.numpy(), 0.0, out=y.numpy())
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        out = torch.empty_like(y)
        np.multiply(grad.contiguous().numpy(), y.numpy() > 0, out=out.numpy())
        return out


_SCALAR_KERNELS = torch.backends.cpu.get_cpu_capability() == "DEFAULT"


class EnsembleMLP(nn.Module):
    """E independent MLPs: x [E, B, in] -> tanh(...) [E, B, out], ReLU hidden layers.

    Model e is initialised from ``init_seeds[e]`` alone (as torch.nn.Linear would initialise it), so a model's
    weights do not depend on how many others share the ensemble.
    """

    def __init__(self, init_seeds: list[int], in_dim: int, out_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.sizes = [in_dim, *hidden, out_dim]
        E = len(init_seeds)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            self.weights.append(nn.Parameter(torch.empty(E, fan_in, fan_out)))
            self.biases.append(nn.Parameter(torch.empty(E, fan_out)))
        with torch.no_grad():
            for e, seed in enumerate(init_seeds):
                g = torch.Generator().manual_seed(int(seed))
                for w, b in zip(self.weights, self.biases):
                    bound = 1.0 / math.sqrt(w.shape[1])
                    w[e].uniform_(-bound, bound, generator=g)
                    b[e].uniform_(-bound, bound, generator=g)

    @classmethod
    def joined(cls, nets: list["EnsembleMLP"]) -> "EnsembleMLP":
        """One ensemble holding copies of the models of ``nets`` (one shape), in order."""
        if len(nets) == 1:
            return nets[0]
        joined = cls.__new__(cls)
        nn.Module.__init__(joined)
        joined.sizes = list(nets[0].sizes)
        joined.weights = nn.ParameterList([nn.Parameter(torch.cat([n.weights[i].detach() for n in nets]))
                                           for i in range(len(nets[0].weights))])
        joined.biases = nn.ParameterList([nn.Parameter(torch.cat([n.biases[i].detach() for n in nets]))
                                          for i in range(len(nets[0].biases))])
        return joined

    @property
    def n_models(self) -> int:
        return self.weights[0].shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.forward_with(list(self.weights), list(self.biases), x)

    @staticmethod
    def forward_with(weights: list[torch.Tensor], biases: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        """The same MLP with explicit parameters (a subset of the models, in r2bc.fit)."""
        last = len(weights) - 1
        for i, (w, b) in enumerate(zip(weights, biases)):
            x = torch.baddbmm(b[:, None, :], x, w)
            x = _relu(x) if i < last else torch.tanh(x)  # tanh: actions stay in VMAS's [-1, 1]
        return x


@dataclass(frozen=True)
class TeamShape:
    """What a team's networks connect: N agents, each observing O values and taking A actions within bounds.

    Where the agents differ (``action_sizes``: VMAS's diff_drive), A is the largest agent's and every agent's
    actions are padded to it: the bounds are then per agent [N][A] (padding -1 to 1) and the padding is 0."""

    n_agents: int
    obs_dim: int
    action_dim: int
    action_low: tuple = ()
    """[A] in the task's units (default: -1 each), or [N][A] where the agents differ."""
    action_high: tuple = ()
    action_sizes: tuple = ()
    """Each agent's number of actions (default: A each)."""

    def __post_init__(self):
        sizes = tuple(int(v) for v in self.action_sizes) or (self.action_dim,) * self.n_agents
        if len(sizes) != self.n_agents or not all(1 <= v <= self.action_dim for v in sizes):
            raise ValueError(f"action_sizes {sizes}: one per agent ({self.n_agents}), each at most {self.action_dim}")
        object.__setattr__(self, "action_sizes", sizes)
        for name, fill in (("action_low", -1.0), ("action_high", 1.0)):
            value = getattr(self, name)
            if value and isinstance(value[0], (list, tuple)):  # per agent
                value = tuple(tuple(float(v) for v in row) for row in value)
                if len(value) != self.n_agents or any(len(row) != self.action_dim for row in value):
                    raise ValueError(f"{name} must have {self.n_agents} rows of {self.action_dim} entries")
            else:
                value = tuple(float(v) for v in value) or (fill,) * self.action_dim
                if len(value) != self.action_dim:
                    raise ValueError(f"{name} has {len(value)} entries, action_dim is {self.action_dim}")
            object.__setattr__(self, name, value)

    @property
    def mixed(self) -> bool:
        """Whether some agent takes fewer actions than A (its actions are padded)."""
        return any(v != self.action_dim for v in self.action_sizes)

    @property
    def mask(self):
        """[N, A] bool: the real elements of a padded team action; None where no agent is padded."""
        return torch.arange(self.action_dim) < torch.tensor(self.action_sizes)[:, None] if self.mixed else None

    @classmethod
    def of(cls, task: Task) -> "TeamShape":
        if task.mixed_actions:
            bounds = task.bounds
            return cls(task.n_agents, observation_size(task), task.action_dim, tuple(map(tuple, bounds.low.tolist())),
                       tuple(map(tuple, bounds.high.tolist())), task.action_sizes)
        return cls(task.n_agents, observation_size(task), task.action_dim, task.action_low, task.action_high)


class Team:
    """The learned policies of S training seeds for a task of N agents (see the module docstring)."""

    def __init__(self, kind: str, seeds: list[int], shape: TeamShape, hidden: tuple[int, ...] = HIDDEN):
        if kind not in KINDS:
            raise ValueError(f"unknown team kind {kind!r}; expected {DECENTRALIZED!r} or {JOINT!r}")
        self.kind, self.seeds, self.shape = kind, list(seeds), shape
        n_agents, obs_dim, action_dim = shape.n_agents, shape.obs_dim, shape.action_dim
        self.S, self.N, self.O, self.A = len(seeds), n_agents, obs_dim, action_dim
        # the networks act in the unit box (tanh); actions leave it scaled to the task's bounds per element
        self.action_low, self.action_high = shape.action_low, shape.action_high
        self.bounds = Bounds(torch.tensor(self.action_low), torch.tensor(self.action_high))
        self.mask = shape.mask
        """[N, A] real action elements (None: all): a decentralized agent's padded outputs are zeroed; a joint
        network outputs the real elements only, every agent's concatenated."""
        if kind == DECENTRALIZED:
            init = [_model_seed(s, agent) for s in seeds for agent in range(n_agents)]
            self.net = EnsembleMLP(init, obs_dim, action_dim, hidden)
        else:
            init = [_model_seed(s, -1) for s in seeds]
            self.net = EnsembleMLP(init, n_agents * obs_dim, sum(shape.action_sizes), hidden)

    @classmethod
    def for_task(cls, task: Task, kind: str, seeds: list[int], hidden: tuple[int, ...] = HIDDEN) -> "Team":
        """Freshly initialised policies of ``kind`` for ``task``, one set per training seed."""
        return cls(kind, seeds, TeamShape.of(task), hidden)

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(self.net.sizes[1:-1])

    @property
    def model_seeds(self) -> list[int]:
        """One integer per model, fixing its minibatch stream in r2bc.fit."""
        if self.kind == DECENTRALIZED:
            return [_model_seed(s, agent) for s in self.seeds for agent in range(self.N)]
        return [_model_seed(s, -1) for s in self.seeds]

    def to_models(self, x: torch.Tensor) -> torch.Tensor:
        """Per-agent tensors [S, M, N, D] -> model inputs [E, M, D'] (D' = N*D for a joint team)."""
        S, M = x.shape[:2]
        if self.kind == DECENTRALIZED:
            return x.permute(0, 2, 1, 3).reshape(S * self.N, M, x.shape[-1])
        return x.reshape(S, M, -1)

    def from_models(self, y: torch.Tensor, S: int) -> torch.Tensor:
        """Model outputs [E, M, D'] -> per-agent tensors [S, M, N, D]; the inverse of ``to_models``."""
        M = y.shape[1]
        if self.kind == DECENTRALIZED:
            return y.reshape(S, self.N, M, -1).permute(0, 2, 1, 3)
        if self.mask is not None:  # the joint output concatenates each agent's real actions
            padded = y.new_zeros(S, M, self.N, self.A)
            padded[..., self.mask] = y
            return padded
        return y.reshape(S, M, self.N, -1)

    def to_unit(self, action: torch.Tensor) -> torch.Tensor:
        """Actions [..., A] in the task's units -> the networks' unit box (what the fit trains on)."""
        return self.bounds.to_unit(action)

    def from_unit(self, u: torch.Tensor) -> torch.Tensor:
        return self.bounds.from_unit(u)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [S, M, N, O] -> actions [S, M, N, A], within the task's bounds."""
        if obs.shape[0] != self.S:
            raise ValueError(f"obs has {obs.shape[0]} seed groups, the team has {self.S}")
        action = self.from_unit(self.from_models(self.net(self.to_models(obs)), self.S))
        return action if self.mask is None else torch.where(self.mask, action, 0.0)

    __call__ = act

    @torch.no_grad()
    def act_each(self, obs: torch.Tensor) -> torch.Tensor:
        """``act``, one episode at a time: episode m's actions are bitwise those of a batch holding it alone.

        A batched matmul picks its kernel by shape, so a row's result can differ in the last bit between a
        batch of three episodes and a batch of one (measured: 1.5e-8), and 100 steps of contact dynamics turn
        that into visible differences. R2BC's rollouts act this way so that a live session, which steps one
        episode at a time, gives ``r2bc train``'s demonstrations exactly. Costs one batched matmul per episode.
        """
        return torch.cat([self.act(obs[:, m : m + 1]) for m in range(obs.shape[1])], dim=1)

    def state_dict(self) -> dict:
        return {"kind": self.kind, "seeds": self.seeds, "sizes": self.net.sizes,
                "params": {k: v.detach().clone() for k, v in self.net.state_dict().items()}}

    def load_state_dict(self, state: dict) -> None:
        if state["kind"] != self.kind or list(state["seeds"]) != self.seeds or list(state["sizes"]) != self.net.sizes:
            raise ValueError("checkpoint is for a different team (kind, seeds or network sizes differ)")
        self.net.load_state_dict(state["params"])


def _model_seed(train_seed: int, agent: int) -> int:
    return (int(train_seed) * 1_000_003 + (agent + 1) * 7_919) % (2**31 - 1)


POLICY_SCHEMA = "r2bc-policy/1"


def save_policy(path: Path, team: Team, task, method: str | None = None, **extra) -> None:
    """Write ``team`` (atomically) with what it is for: task, method, agent count, observation and action sizes
    and bounds, the training seeds, the network sizes and the r2bc version (plus any ``extra`` fields)."""
    save_torch(path, {"schema": POLICY_SCHEMA, "r2bc_version": __version__, "task": task.name, "method": method,
                "kind": team.kind, "seeds": team.seeds, "n_agents": team.N, "obs_dim": team.O,
                "action_dim": team.A, "action_low": _lists(team.action_low), "action_high": _lists(team.action_high),
                "action_sizes": list(team.shape.action_sizes), "action_units": list(task.action_units),
                "hidden": list(team.hidden), **extra, "team": team.state_dict()})


def load_policy(path: Path) -> tuple[Team, dict]:
    """A policy file written by ``save_policy``: (the Team, its description). One-line errors for anything else."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no policy file at {path}")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path} is not a readable r2bc policy ({exc.__class__.__name__})") from None
    if not isinstance(saved, dict) or saved.get("schema") != POLICY_SCHEMA:
        raise ValueError(f"{path} is not an r2bc policy file (expected schema {POLICY_SCHEMA!r})")
    shape = TeamShape(saved["n_agents"], saved["obs_dim"], saved["action_dim"], _tuples(saved["action_low"]),
                      _tuples(saved["action_high"]), tuple(saved.get("action_sizes", ())))
    team = Team(saved["kind"], saved["seeds"], shape, tuple(saved["hidden"]))
    team.load_state_dict(saved["team"])
    return team, {k: v for k, v in saved.items() if k != "team"}


def _lists(bounds: tuple) -> list:
    return [list(row) if isinstance(row, tuple) else row for row in bounds]


def _tuples(bounds: list) -> tuple:
    return tuple(tuple(row) if isinstance(row, list) else row for row in bounds)
