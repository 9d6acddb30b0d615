"""Demonstrations that travel: a session's or a run's buffers as one Minari dataset per agent.

R2BC's buffers are single-robot demonstrations — in each episode one robot is driven and labelled while the
others act — which is the shape of a Minari dataset: one agent, its observations, the actions taken. So
``export_minari`` writes, for every agent n, the dataset ``r2bc/<task>-agent<n>-v0`` holding every episode in
which agent n was demonstrated: its local observations and the demonstrator's labels (the actions it applied,
in the task's units), step by step, bitwise as the buffer holds them.

Minari asks for one observation more than actions (the state after the last one). r2bc records the state each
label was made in, not the state that followed the final step, so an episode's last observation repeats its
last recorded one; rewards are not part of a demonstration buffer and are zeros; an episode ends truncated (its
recorded steps ran out), never terminated. The metadata says all of this, with the task, the demonstrator, the
action bounds, the source folder and the r2bc version.

Sources: a studio session folder (``r2bc teach``), or a run folder (``r2bc train``) with ``--method`` and the
training ``--seed`` whose buffer to take (a run's ``<method>/state.pt``).
"""

from __future__ import annotations

import json
import os
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import numpy as np

from r2bc import __version__
from r2bc.buffer import Buffers

MINARI_NAMESPACE = "r2bc"


def read_source(folder: Path, method: str = "r2bc", seed: int = 0) -> tuple[Buffers, str, dict]:
    """(buffer of one seed, task name, what demonstrated it) from a session or a run folder."""
    folder = Path(folder)
    if (folder / "config.json").exists():  # a run folder of r2bc train
        from r2bc.methods import MethodState
        from r2bc.storage.files import load_torch

        config = json.loads((folder / "config.json").read_text())["config"]
        state_file = folder / method / "state.pt"
        if method not in config["methods"] or not state_file.exists():
            raise ValueError(f"run folder {folder} has no {method!r} buffer; it ran {', '.join(config['methods'])}")
        if not 0 <= seed < config["seeds"]:
            raise ValueError(f"run folder {folder} trained seeds 0..{config['seeds'] - 1}, not {seed}")
        buffer = MethodState.from_dict(load_torch(state_file)).buffer
        pick = lambda x: x[seed : seed + 1]
        who = {"source": "run", "method": method, "seed": seed, "demonstrator": config["demonstrator"]}
        return Buffers(pick(buffer.obs), pick(buffer.label), pick(buffer.keep)), config["task"], who
    from r2bc.session import Session, SessionConfig

    try:
        config = SessionConfig.of_folder(folder)
    except (FileNotFoundError, ValueError) as e:
        raise ValueError(f"{folder} is neither a session folder (r2bc teach) nor a run folder (r2bc train): {e}")
    session = Session(folder, config)
    who = {"source": "session", "mode": config.mode, "demonstrator": config.demonstrator.to_json()}
    return session.buffer(), config.task, who


def agent_episodes(buffer: Buffers, agent: int) -> list[dict]:
    """Every episode in which ``agent`` was demonstrated: {"index", "observations" [K, O], "actions" [K, A]}."""
    out = []
    for e in range(buffer.n_episodes):
        kept = buffer.keep[0, e, :, agent]
        if kept.any():
            out.append({"index": e, "observations": buffer.obs[0, e, :, agent][kept].numpy(),
                        "actions": buffer.label[0, e, :, agent][kept].numpy()})
    return out


@contextmanager
def _datasets_at(root: Path):
    """Minari keeps its datasets under MINARI_DATASETS_PATH: this export's folder while it writes or reads."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def dataset_id(task_slug: str, agent: int) -> str:
    return f"{MINARI_NAMESPACE}/{task_slug}-agent{agent}-v0"


def export_minari(folder: Path, out: Path, method: str = "r2bc", seed: int = 0,
                  progress=print) -> list[str]:
    """Write one Minari dataset per demonstrated agent of ``folder`` under ``out``; their ids."""
    import minari
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    from r2bc.tasks import get_task, task_slug

    buffer, task_name, who = read_source(folder, method, seed)
    task = get_task(task_name)
    low, high = task.bounds.low.numpy(), task.bounds.high.numpy()
    ids = []
    with _datasets_at(out):
        for agent in range(task.n_agents):
            episodes = agent_episodes(buffer, agent)
            if not episodes:
                progress(f"agent {agent}: no demonstrations, no dataset")
                continue
            a_low, a_high = (low[agent], high[agent]) if low.ndim == 2 else (low, high)
            mine = [EpisodeBuffer(id=i, observations=np.concatenate([ep["observations"], ep["observations"][-1:]]),
                                  actions=ep["actions"], rewards=np.zeros(len(ep["actions"])),
                                  terminations=np.zeros(len(ep["actions"]), bool),
                                  truncations=np.arange(len(ep["actions"])) == len(ep["actions"]) - 1)
                    for i, ep in enumerate(episodes)]
            name = dataset_id(task_slug(task), agent)
            if name in minari.list_local_datasets():
                raise FileExistsError(f"{Path(out) / name} exists: give another --out, or remove it")
            observation_space = spaces.Box(-np.inf, np.inf, episodes[0]["observations"].shape[1:], np.float32)
            action_space = spaces.Box(a_low.astype(np.float32), a_high.astype(np.float32), dtype=np.float32)
            with warnings.catch_warnings():  # no environment, link or e-mail to give: the description says what the data are
                warnings.filterwarnings("ignore", message=".*(eval_env|env_spec|code_permalink|author_email).*", category=UserWarning)
                dataset = minari.create_dataset_from_buffers(
                    name, mine, observation_space=observation_space, action_space=action_space,
                    algorithm_name=f"r2bc {who['source']} ({who.get('method', who.get('mode'))})", author="r2bc",
                    description=(f"Agent {agent} of {task.name}: its local observations and the demonstrator's "
                                 f"labels from {folder} (r2bc {__version__}), no VMAS environment attached. The "
                                 "last observation of an episode repeats its last recorded one (r2bc records the "
                                 "state each label was made in); rewards are not recorded (zeros); episodes end "
                                 "truncated."),
                    data_format="arrow")
            dataset.storage.update_metadata({"r2bc": json.dumps({
                "task": task.name, "agent": agent, "n_agents": task.n_agents, "dt": task.dt,
                "action_low": a_low.tolist(), "action_high": a_high.tolist(), "action_units": "the task's",
                "source": str(Path(folder).resolve()), "episodes": [ep["index"] for ep in episodes],
                "r2bc_version": __version__, **who})})
            ids.append(name)
            progress(f"agent {agent}: {len(mine)} episodes, {sum(len(ep['actions']) for ep in episodes)} steps "
                     f"-> {Path(out) / name}")
    return ids


def load_minari(out: Path, name: str):
    """``minari.load_dataset(name)`` from the export folder ``out``."""
    import minari

    with _datasets_at(out):
        return minari.load_dataset(name)


def r2bc_metadata(dataset) -> Optional[dict]:
    raw = dataset.storage.metadata.get("r2bc")
    return json.loads(raw) if raw else None
