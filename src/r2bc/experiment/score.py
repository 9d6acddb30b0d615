"""``r2bc eval``: a session's current policies, or a policy file, scored on the 50 evaluation episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from r2bc.evaluate import evaluate, reference, saturation_note
from r2bc.experts import load_expert
from r2bc.policies import load_policy
from r2bc.session import Session
from r2bc.tasks import get_task, observation_size


def score_policies(target: Path, expert: Optional[str] = None) -> list[str]:
    """One line per training seed: normalized score, return, success. ``expert``: the checkpoint defining the
    score's 1 for a policy file (a session uses its own)."""
    path = Path(target)
    if path.is_dir() and (path / "session.json").exists():
        session = Session.open(path)
        if session.version == 0:
            raise ValueError(f"session {path} has no refit policies yet (it holds {session.demos} demonstrations)")
        policy_file, expert = session.policy_path(session.version), session.config.expert
    elif path.is_file():
        policy_file = path
    elif path.is_dir() and any(path.glob("*/policy.pt")):
        raise ValueError(f"{path} is a run folder: give one of its policies, e.g. {next(path.glob('*/policy.pt'))}")
    else:
        raise FileNotFoundError(f"{path} is neither a session folder nor a policy file")
    team, info = load_policy(policy_file)
    task = get_task(info["task"])
    if info["obs_dim"] != observation_size(task):
        raise ValueError(f"{policy_file} takes observations of size {info['obs_dim']}, task {task.name} has "
                         f"{observation_size(task)}")
    ref = reference(task, load_expert(task, expert, obs_dim=observation_size(task)))
    episodes = evaluate(task, team.act, groups=len(team.seeds))
    lines = []
    for i, seed in enumerate(team.seeds):
        ret = episodes.returns[i].mean().item()
        lines.append(f"{policy_file}: seed {seed}, {info.get('demos', '?')} demonstrations: normalized score "
                     f"{ref.normalize(ret):.3f} (return {ret:.3f}; random {ref.random_return:.3f}, expert "
                     f"{ref.expert_return:.3f}), success "
                     + (f"{episodes.success[i].float().mean().item():.0%}" if task.has_success else "n/a (the scenario "
                        "has no done())"))
    note = saturation_note(task.name, ref.expert_return, ref.random_return, ref.still_return)
    return lines + ([note] if note else [])
