"""Run exported policies with numpy alone: no torch, no VMAS, no r2bc training stack.

    from r2bc.robot.runtime import load
    controller = load("exported/")          # the folder ``r2bc export`` wrote
    actions = controller.act(observations)  # [N, O] -> [N, A], in the contract's action units

A decentralized export holds one network per robot (``robot_<i>.npz``): robot i's action depends on its own
observation only, as on the robots. A joint export (JBC) is one controller for the whole team over every
robot's observation (``joint.npz``), for the centralized deployment the paper also ran. ``contract.json``
says what the numbers mean; ``load`` checks the weights against the hashes it records.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from r2bc.scaling import Bounds

CONTRACT = "contract.json"


class Network:
    """An MLP with ReLU hidden layers and a tanh output scaled to the action bounds."""

    def __init__(self, arrays: dict, low: np.ndarray, high: np.ndarray):
        n = len([k for k in arrays if k.startswith("w")])
        self.weights = [arrays[f"w{i}"].astype(np.float32) for i in range(n)]
        self.biases = [arrays[f"b{i}"].astype(np.float32) for i in range(n)]
        self.bounds = Bounds(low.astype(np.float32), high.astype(np.float32))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            x = np.maximum(x, 0) if i < len(self.weights) - 1 else np.tanh(x)
        return self.bounds.from_unit(x)


class Controller:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.contract = json.loads((self.folder / CONTRACT).read_text())
        c = self.contract
        self.n_robots, self.obs_dim, self.action_dim = c["n_robots"], c["observation"]["size"], c["action"]["size"]
        low, high = np.array(c["action"]["low"], dtype=np.float32), np.array(c["action"]["high"], dtype=np.float32)
        self.low, self.high = low, high
        self.joint = c["kind"] == "joint"
        self.networks = []
        for name in c["files"]:
            data = (self.folder / name).read_bytes()
            if hashlib.sha256(data).hexdigest() != c["sha256"][name]:
                raise ValueError(f"{self.folder / name} does not match the hash in {CONTRACT}: the weights changed")
            with np.load(self.folder / name) as arrays:
                self.networks.append(Network(dict(arrays), np.tile(low, self.n_robots) if self.joint else low,
                                             np.tile(high, self.n_robots) if self.joint else high))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """[N, O] each robot's observation -> [N, A] each robot's action."""
        obs = np.asarray(observations, dtype=np.float32)
        if obs.shape != (self.n_robots, self.obs_dim):
            raise ValueError(f"observations must be [{self.n_robots}, {self.obs_dim}], got {list(obs.shape)}")
        if not np.isfinite(obs).all():
            raise ValueError("observations must be finite")
        if self.joint:
            return self.networks[0](obs.reshape(1, -1)).reshape(self.n_robots, self.action_dim)
        return np.stack([net(obs[i : i + 1])[0] for i, net in enumerate(self.networks)])


def load(folder) -> Controller:
    return Controller(Path(folder))
