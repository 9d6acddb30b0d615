"""The studio's two other views besides teaching: watch and intervene, and replay.

Watch: the team runs on its current policies; the person selects a robot (Tab / d-pad) and holds RB (or
Shift) to take it over, within the session's budget — the takeover rule and its record are r2bc.takeovers',
the same as a supervised deployment's. Replay: a recorded episode re-simulated from its initial state and
executed actions (the physics are deterministic), or an imported deployment drawn from its logged poses.
"""

from __future__ import annotations

from typing import Optional

from r2bc.rollout import Rollout
from r2bc.session import Session
from r2bc.storage.episodes import read_episode
from r2bc.takeovers import TakeoverBudget, Takeovers
from r2bc.tasks import make_env
from r2bc.web.world import VIEW, geometry, poses, replay_message


class Watch:
    """The person's hold and selection, and the takeovers of the episode being watched."""

    def __init__(self, budget: TakeoverBudget, period: float):
        self.budget, self.period = budget, period
        self.selected = 0
        self.held = False
        self.takeovers = Takeovers(budget, period)

    def start_episode(self) -> None:
        self.held = False
        self.takeovers = Takeovers(self.budget, self.period)

    def on_input(self, hold: bool, robot: Optional[int]) -> int:
        """Take the page's hold and selection; returns the robot its stick drives now."""
        self.held = hold
        if robot is not None:
            self.selected = robot
        active = self.takeovers.active
        return active.robot if active is not None else self.selected

    def tick(self, t: int) -> Optional[int]:
        """The robot taken over at step ``t``, if any (the budget is enforced here, never by the page)."""
        return self.takeovers.update(t, self.selected if self.held else None, by="person")

    def end(self, t: int, why: str) -> list[dict]:
        """The episode is over: end a takeover in progress; the takeovers' records."""
        self.takeovers.end(t, why)
        return self.takeovers.records()

    def status(self, t: int) -> dict:
        """What the page's budget panel shows after step ``t``."""
        active = self.takeovers.active
        return {"active": active is not None, "selected": self.selected,
                "robot": active.robot if active is not None else None,
                "seconds_left": self.takeovers.seconds_left(t - 1), "left": self.takeovers.left,
                "of": self.budget.count}


def replay(session: Session, kind: str, index: int) -> dict:
    """The page's replay message of a recorded episode (``kind``: demonstration, watch or deployment), or an
    error message when there is none."""
    task = session.task
    if kind == "deployment":
        logs = session.deployments()
        if not 0 <= index < len(logs):
            return {"type": "error", "message": f"no imported deployment {index}"}
        return replay_message(logs[index], task, index)
    path = session.episode_path(index) if kind == "demonstration" else session.watch_path(index)
    if not path.exists():
        return {"type": "error", "message": f"no recorded {kind} episode {index}"}
    ep = read_episode(path, task)
    env = make_env(task, 1)
    rollout = Rollout(task, env, [ep.record["seed"]])
    frames, geo = [poses(env)], geometry(env, task)
    for action in ep.action:
        rollout.step(action[None])
        frames.append(poses(env))
    return {"type": "replay", "kind": kind, "index": index, "record": ep.record, "geometry": geo,
            "frames": frames, "dt": task.dt, "view": VIEW}
