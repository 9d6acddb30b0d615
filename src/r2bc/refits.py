"""What a studio session hands its refit worker, and what comes back (r2bc.session, r2bc.studio.jobs)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from r2bc.fit import FitSettings
from r2bc.policies import TeamShape


@dataclass(frozen=True)
class RefitJob:
    """What a refit worker needs: the team to warm-start from and what it is fit on — the files of the
    demonstrations (in order; the worker keeps the ones it has read, r2bc.studio.jobs.refit) and the takeovers'
    buffer (small, read here each time; None without any)."""

    version: int
    fit_index: int
    demos: int
    shape: TeamShape
    seed: int
    hidden: tuple
    team: dict
    demo_files: tuple
    extra: Optional[dict]
    fit: FitSettings
    session: str
    """the session's folder: the worker's buffers are kept per session"""
    task: str
    ensemble: Optional[dict] = None
    """The uncertainty turn rule's bootstrap networks, refit beside the team (r2bc.needs); None without it."""


@dataclass(frozen=True)
class RefitResult:
    version: int
    demos: int
    team: dict
    steps: int
    train_loss: float
    holdout_loss: float
    seconds: float
    ensemble: Optional[dict] = None
