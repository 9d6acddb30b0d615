"""``r2bc export``: a run's or a session's policies as plain arrays with a contract, for r2bc.robot.runtime.

Writes into DIR: ``robot_<i>.npz`` (one per robot, decentralized policies) or ``joint.npz`` (one controller for
the team, joint policies), and ``contract.json``: task, robot profile and arena, the observation layout and
its scaling, the action bounds, units and order, the control period, the r2bc version, a sha256 of each
weights file and one over the whole contract (r2bc.robot.runtime.read_contract checks both). With
``onnx=True`` also ``robot_<i>.onnx`` / ``joint.onnx`` (the ``onnx`` extra).
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from r2bc import __version__
from r2bc.policies import DECENTRALIZED, Team, load_policy
from r2bc.robot.runtime import CONTRACT, FORMAT, content_hash
from r2bc.scaling import Bounds
from r2bc.storage.files import atomic_write, write_json
from r2bc.tasks import get_task
from r2bc.tasks.robots.profiles import ARENA, PROFILES

OBSERVATION_LAYOUTS = {
    "robot_navigation": ["pos x", "pos y", "vel x", "vel y", "cos heading", "sin heading", "goal ahead",
                         "goal left"] + [f"lidar {k} (range - distance; ray k at heading + k*30 deg)" for k in range(12)],
    "block_pushing": ["pos x", "pos y", "vel x", "vel y", "cos heading", "sin heading", "box ahead", "box left",
                      "cos box heading - heading", "sin box heading - heading", "goal x - box x", "goal y - box y",
                      "box vel x", "box vel y"],
}


def find_policy(source: Path) -> Path:
    """A policy file: given, the latest of a session, or the one policy.pt of a run folder's method."""
    source = Path(source)
    if source.is_file():
        return source
    if (source / "session.json").exists():
        policies = sorted((source / "policies").glob("policy_v*.pt"))
        if not policies:
            raise ValueError(f"session {source} has no refit policies yet")
        return policies[-1]
    if (source / "policy.pt").exists():
        return source / "policy.pt"
    found = sorted(source.glob("*/policy.pt"))
    if len(found) == 1:
        return found[0]
    if found:
        raise ValueError(f"{source} holds several methods' policies ({', '.join(p.parent.name for p in found)}); "
                         f"give one, e.g. {found[0].parent}")
    raise FileNotFoundError(f"no policy in {source} (a run folder's method, a session, or a policy.pt)")


def _layers(team: Team, model: int) -> dict:
    net = team.net
    arrays = {}
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        arrays[f"w{i}"] = w[model].detach().numpy().astype(np.float32)
        arrays[f"b{i}"] = b[model].detach().numpy().astype(np.float32)
    return arrays


def _write(path: Path, arrays: dict) -> str:
    def savez(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would add .npz to a path's name
            np.savez(f, **arrays)

    return hashlib.sha256(atomic_write(path, savez).read_bytes()).hexdigest()


def export(source: Path, out: Path, seed_index: int = 0, onnx: bool = False) -> Path:
    """Export the policies of ``source`` (training seed ``seed_index`` of a multi-seed run) into ``out``."""
    policy_file = find_policy(Path(source))
    team, info = load_policy(policy_file)
    task = get_task(info["task"])
    if not 0 <= seed_index < len(team.seeds):
        raise ValueError(f"{policy_file} holds training seeds {team.seeds}; --seed-index {seed_index} is not one")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files, hashes = [], {}
    if team.kind == DECENTRALIZED:
        for i in range(team.N):
            name = f"robot_{i}.npz"
            hashes[name] = _write(out / name, _layers(team, seed_index * team.N + i))
            files.append(name)
        note = "one network per robot: robot i's action from robot i's observation alone"
    else:
        name = "joint.npz"
        hashes[name] = _write(out / name, _layers(team, seed_index))
        files.append(name)
        note = ("a joint policy (JBC) maps every robot's observation to every robot's action: it cannot run one "
                "per robot, so it is one controller for the team (the paper's centralized deployment)")
    profile = PROFILES.get(task.robot) if task.robot else None
    contract = {
        "format": FORMAT, "r2bc_version": __version__, "task": task.name, "kind": team.kind, "note": note,
        "method": info.get("method"), "source": str(policy_file), "training_seed": team.seeds[seed_index],
        "n_robots": team.N, "files": files, "sha256": hashes,
        "observation": {"size": team.O, "layout": OBSERVATION_LAYOUTS.get(task.name),
                        "units": "VMAS units: positions and velocities in metres (per second) divided by "
                                 "arena.metres_per_unit; angles in radians",
                        "builder": "r2bc.robot.observe" if task.robot else None},
        "action": {"size": team.A, "low": _lists(team.action_low), "high": _lists(team.action_high),
                   "units": list(task.action_units), "order": list(task.action_units),
                   # robots that differ: bounds per robot [N][size], robot i's actions its first sizes[i]; a joint
                   # network's output is every robot's real actions, concatenated
                   **({"sizes": list(team.shape.action_sizes)} if team.mask is not None else {})},
        "control_period_s": task.dt, "horizon_steps": task.horizon,
        "network": {"hidden": list(team.net.sizes[1:-1]), "activation": "relu", "output": "tanh scaled to [low, high]"},
        "robot": asdict(profile) if profile else None, "arena": asdict(ARENA) if task.robot else None,
    }
    if onnx:
        contract["onnx"] = _export_onnx(team, seed_index, out, files)
    contract = json.loads(json.dumps(contract, default=float))  # hashed exactly as it will be read back
    contract["content_sha256"] = content_hash(contract)
    write_json(out / CONTRACT, contract)
    return out


def _lists(bounds: tuple) -> list:
    return [list(row) if isinstance(row, tuple) else row for row in bounds]


class _One(torch.nn.Module):
    """One model of a Team's ensemble as a plain module, for ONNX."""

    def __init__(self, team: Team, model: int, joint: bool, robot: int = 0):
        super().__init__()
        net = team.net
        self.weights = torch.nn.ParameterList([torch.nn.Parameter(w[model].detach().clone()) for w in net.weights])
        self.biases = torch.nn.ParameterList([torch.nn.Parameter(b[model].detach().clone()) for b in net.biases])
        low, high = team.bounds.low.expand(team.N, team.A), team.bounds.high.expand(team.N, team.A)
        mask = team.mask if team.mask is not None else torch.ones(team.N, team.A, dtype=torch.bool)
        if joint:  # the output: every robot's real actions, concatenated
            self.bounds, self.real = Bounds(low[mask], high[mask]), None
        else:
            self.bounds, self.real = Bounds(low[robot], high[robot]), mask[robot].float()

    def forward(self, x):
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            x = torch.relu(x) if i < last else torch.tanh(x)
        x = self.bounds.from_unit(x)
        return x if self.real is None else x * self.real  # a robot's padding is 0


def _export_onnx(team: Team, seed_index: int, out: Path, files: list) -> list:
    try:
        import onnx  # noqa: F401
    except ImportError:
        raise ValueError("ONNX export needs the onnx extra: pip install -e '.[onnx]'") from None
    names = []
    joint = team.kind != DECENTRALIZED
    for k, npz in enumerate(files):
        model = seed_index if joint else seed_index * team.N + k
        module = _One(team, model, joint, robot=k).eval()
        example = torch.zeros(1, team.O * (team.N if joint else 1))
        name = npz.replace(".npz", ".onnx")
        with warnings.catch_warnings():  # torch 2.13 warns that the TorchScript exporter is deprecated
            warnings.simplefilter("ignore")
            torch.onnx.export(module, (example,), str(out / name), input_names=["observation"],
                              output_names=["action"], dynamic_axes={"observation": {0: "batch"}, "action": {0: "batch"}},
                              dynamo=False)
        names.append(name)
    return names
