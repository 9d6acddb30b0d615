"""Run exported policies with numpy alone: no torch, no VMAS, no r2bc training stack.

    from r2bc.robot.runtime import load
    controller = load("exported/")          # the folder ``r2bc export`` wrote
    actions = controller.act(observations)  # [N, O] -> [N, A], in the contract's action units

A decentralized export holds one network per robot (``robot_<i>.npz``): robot i's action depends on its own
observation only, as on the robots. A joint export (JBC) is one controller for the whole team over every
robot's observation (``joint.npz``), for the centralized deployment the paper also ran. ``contract.json``
says what the numbers mean; ``load`` refuses an export that is damaged, edited, foreign or newer
(``read_contract``: format, version, fields, one hash over the contract and one per weights file).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from r2bc import __version__
from r2bc.scaling import Bounds

CONTRACT = "contract.json"
FORMAT_NAME, FORMAT_VERSION = "r2bc-export", 2
FORMAT = f"{FORMAT_NAME}/{FORMAT_VERSION}"
KINDS = ("decentralized", "joint")


class ContractError(ValueError):
    """An export that must not run: a one-line reason."""


def content_hash(contract: dict) -> str:
    """sha256 over everything the contract says (the weights' hashes included) but this hash itself."""
    body = {k: v for k, v in contract.items() if k != "content_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _version(text: str) -> tuple:
    try:
        return tuple(int(part) for part in str(text).split("+")[0].split(".")[:3])
    except ValueError:
        raise ContractError(f"r2bc_version {text!r} is not a version number") from None


def read_contract(folder: Path) -> dict:
    """The folder's contract.json, checked: format and version, its fields, its own hash and its weights' —
    a ContractError with one line for each way an export can be damaged or foreign."""
    path = Path(folder) / CONTRACT
    if not path.is_file():
        raise ContractError(f"{folder} has no {CONTRACT}: give a folder that r2bc export wrote")
    try:
        contract = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        where = f" at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise ContractError(f"{path} is not valid JSON{where}: the export is damaged; export it again") from None
    if not isinstance(contract, dict):
        raise ContractError(f"{path} is not a JSON object: the export is damaged; export it again")
    fmt = contract.get("format")
    name, _, number = str(fmt).partition("/")
    if fmt is None or name != FORMAT_NAME or not number.isdigit():
        raise ContractError(f"{path} is not an r2bc export (format {fmt!r}; expected {FORMAT})")
    if int(number) > FORMAT_VERSION:
        raise ContractError(f"{path} has format {fmt}, newer than this r2bc reads ({FORMAT}): upgrade r2bc "
                            f"(this is {__version__}) to deploy it")
    if int(number) < FORMAT_VERSION:
        raise ContractError(f"{path} has format {fmt}, from an older r2bc without a hash over the contract: "
                            f"export the policies again with this one ({__version__})")
    written = contract.get("r2bc_version")
    if written is None or _version(written) > _version(__version__):
        raise ContractError(f"{path} was written by r2bc {written}, newer than this {__version__}: upgrade r2bc")
    missing = [k for k in ("task", "kind", "n_robots", "files", "sha256", "content_sha256", "observation",
                           "action", "control_period_s") if k not in contract]
    if missing:
        raise ContractError(f"{path} lacks {', '.join(missing)}: the export is damaged; export it again")
    files, hashes = contract["files"], contract["sha256"]
    if not (isinstance(files, list) and isinstance(hashes, dict) and files
            and all(isinstance(f, str) and Path(f).name == f and f.endswith(".npz") for f in files)):
        raise ContractError(f"{path}: files must list the weights files (plain .npz names) and sha256 their hashes")
    for name in files:
        if name not in hashes:
            raise ContractError(f"{path} names {name} but records no hash for it: the export is damaged")
        if not (Path(folder) / name).is_file():
            raise ContractError(f"{Path(folder) / name} is missing: the export is incomplete; export it again")
        if hashlib.sha256((Path(folder) / name).read_bytes()).hexdigest() != hashes[name]:
            raise ContractError(f"{Path(folder) / name} does not match the hash in {CONTRACT}: the weights changed")
    if content_hash(contract) != contract["content_sha256"]:
        raise ContractError(f"{path} was changed after export (its content no longer matches content_sha256): "
                            f"export the policies again rather than editing the contract")
    _check_fields(contract, path)
    return contract


def _check_fields(c: dict, path: Path) -> None:
    """What a hash cannot vouch for: a contract consistent in itself."""
    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ContractError(f"{path}: {what}")

    need(c["kind"] in KINDS, f"kind must be one of {', '.join(KINDS)}, got {c['kind']!r}")
    need(isinstance(c["n_robots"], int) and c["n_robots"] > 0, "n_robots must be a positive integer")
    need(len(c["files"]) == (1 if c["kind"] == "joint" else c["n_robots"]),
         f"a {c['kind']} export of {c['n_robots']} robots has {'one file' if c['kind'] == 'joint' else 'one file per robot'}, "
         f"this one {len(c['files'])}")
    action = c["action"]
    need(isinstance(action, dict) and all(k in action for k in ("size", "low", "high")), "action lacks size, low or high")
    low, high = np.asarray(action["low"], dtype=float), np.asarray(action["high"], dtype=float)
    sizes = action.get("sizes")
    shape = (action["size"],) if sizes is None else (c["n_robots"], action["size"])
    need(sizes is None or (isinstance(sizes, list) and len(sizes) == c["n_robots"]
                           and all(isinstance(v, int) and 1 <= v <= action["size"] for v in sizes)),
         "action.sizes must give each robot's number of actions, at most action.size")
    need(low.shape == high.shape == shape and np.isfinite(low).all() and np.isfinite(high).all()
         and (low < high).all(), "the action bounds must be finite, one pair per action"
         + (" of each robot" if sizes else "") + ", low < high")
    need(isinstance(c["observation"], dict) and isinstance(c["observation"].get("size"), int), "observation.size")
    period = c["control_period_s"]
    need(isinstance(period, (int, float)) and 0 < period < 10, f"control_period_s must be in (0, 10) s, got {period!r}")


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
        self.contract = c = read_contract(self.folder)
        self.n_robots, self.obs_dim, self.action_dim = c["n_robots"], c["observation"]["size"], c["action"]["size"]
        low, high = np.array(c["action"]["low"], dtype=np.float32), np.array(c["action"]["high"], dtype=np.float32)
        self.low, self.high = low, high
        # robots that differ (action.sizes): robot i's actions are its first sizes[i], the rest 0
        N, A = self.n_robots, self.action_dim
        self.sizes = c["action"].get("sizes") or [A] * N
        self.real = np.arange(A)[None, :] < np.array(self.sizes)[:, None]  # [N, A]
        per_robot = lambda b: b if b.ndim == 2 else np.tile(b, (N, 1))
        self.joint = c["kind"] == "joint"
        self.networks = []
        width = self.obs_dim * self.n_robots if self.joint else self.obs_dim
        for i, name in enumerate(c["files"]):
            with np.load(self.folder / name) as arrays:  # a joint network outputs every robot's real actions
                net = Network(dict(arrays), per_robot(low)[self.real] if self.joint else per_robot(low)[i],
                              per_robot(high)[self.real] if self.joint else per_robot(high)[i])
            sizes = [w.shape for w in net.weights]
            if sizes[0][0] != width or sizes[-1][1] != len(net.bounds.low) or \
                    any(a[1] != b[0] for a, b in zip(sizes, sizes[1:])):
                raise ContractError(f"{self.folder / name}: layers {sizes} do not map the contract's {width} "
                                    f"observation values to {len(net.bounds.low)} actions")
            self.networks.append(net)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """[N, O] each robot's observation -> [N, A] each robot's action."""
        obs = np.asarray(observations, dtype=np.float32)
        if obs.shape != (self.n_robots, self.obs_dim):
            raise ValueError(f"observations must be [{self.n_robots}, {self.obs_dim}], got {list(obs.shape)}")
        if not np.isfinite(obs).all():
            raise ValueError("observations must be finite")
        actions = np.zeros((self.n_robots, self.action_dim), dtype=np.float32)
        if self.joint:
            actions[self.real] = self.networks[0](obs.reshape(1, -1))[0]
            return actions
        for i, net in enumerate(self.networks):
            actions[i, : self.sizes[i]] = net(obs[i : i + 1])[0, : self.sizes[i]]
        return actions


def load(folder) -> Controller:
    return Controller(Path(folder))
