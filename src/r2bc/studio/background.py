"""The studio's background jobs: the reference, refits and scores in worker processes (r2bc.studio.jobs),
taken in between ticks and applied to the session between episodes.

A refit is started as soon as one is due (Algorithm 1: after every k-th round) and only one at a time; its
policies are swapped in between episodes only, never during one. Each refitted version is then scored on the
50 evaluation episodes in the other worker, for the page's chart.
"""

from __future__ import annotations

import asyncio
import json
from concurrent.futures import Future
from typing import Optional

from r2bc.policies import load_policy
from r2bc.session import RefitResult, Session
from r2bc.storage.files import write_json
from r2bc.studio import jobs


class BackgroundJobs:
    def __init__(self, session: Session, refits=None, evaluations=None):
        self.session = session
        self.refits = refits if refits is not None else jobs.background_worker()
        self.evaluations = evaluations if evaluations is not None else jobs.background_worker()
        self._refit: Optional[Future] = None
        self.pending: list[RefitResult] = []
        """Refits done but not yet swapped in (an episode is running)."""
        self._scores: list[Future] = []
        self.reference: Optional[dict] = None

    async def start(self) -> None:
        """Measure (or read) the score's reference; start the refit and the scores that are due."""
        ref_file = self.session.folder / "reference.json"
        if ref_file.exists():
            self.reference = json.loads(ref_file.read_text())
        else:  # kept beside the expert once measured: a study's later steps, a new session, read it at once
            job = jobs.ReferenceJob(self.session.task.name, self.session.config.expert)
            self.reference = jobs.kept_reference_of(job) or \
                await asyncio.wrap_future(self.evaluations.submit(jobs.measure_reference, job))
            write_json(ref_file, self.reference)
        self.maybe_refit()
        for v in self.session.unscored_versions():
            self._submit_score(v)

    def close(self) -> None:
        self.refits.close()
        self.evaluations.close()

    @property
    def refitting(self) -> bool:
        return self._refit is not None

    @property
    def idle(self) -> bool:
        """No refit or score in flight or waiting to be applied."""
        return self._refit is None and not self.pending and not self._scores

    def state(self) -> str:
        """What the page's session panel says of the policies."""
        if self._refit is not None:
            return "refitting"
        return "up to date" if self.session.version >= self.session.refits_due else "due"

    def maybe_refit(self) -> None:
        if self._refit is not None or self.pending:
            return
        job = self.session.refit_job()
        if job is not None:
            self._refit = self.refits.submit(jobs.refit, job)

    async def poll(self, between_episodes: bool, broadcast, progress, block: bool = False) -> None:
        """Take in finished refits and scores (``block``: wait for the refit in flight); apply refits when
        ``between_episodes``; tell the pages (``broadcast``, with ``progress()``) what changed."""
        if self._refit is not None and (self._refit.done() or block):
            result = await asyncio.wrap_future(self._refit)
            self._refit = None
            self.pending.append(result)
        if self.pending and between_episodes:  # swap policies between episodes only
            for result in self.pending:
                self.session.apply_refit(result)
                self._submit_score(result.version)
                await broadcast({"type": "refit", "version": result.version, "demos": result.demos,
                                 "seconds": result.seconds, **progress()})
            self.pending = []
            self.maybe_refit()
        for fut in [f for f in self._scores if f.done()]:
            self._scores.remove(fut)
            score = fut.result().to_json()
            self.session.record_score(score)
            await broadcast({"type": "score", **score, **progress()})
        if block and self._refit is None and not self.pending:
            await asyncio.sleep(0.01)

    def _submit_score(self, version: int) -> None:
        path = self.session.policy_path(version)
        if not path.exists():
            return
        team, info = load_policy(path)
        s = self.session
        job = jobs.ScoreJob(task=s.task.name, version=version, demos=info.get("demos"), shape=team.shape,
                            seed=s.config.seed, hidden=s.config.hidden, team=team.state_dict(),
                            reference=self.reference)
        self._scores.append(self.evaluations.submit(jobs.score, job))
