"""A participant's walk through a study: consent -> practice -> each condition (a studio session) -> its TLX ->
a break -> ... -> SUS -> comment -> thanks. The walk is the study folder's state, never kept elsewhere: the step
a participant is at is the first one the folder does not show done, so a server killed at any point resumes
every participant where they were (a condition's studio session resumes from its own folder).

``r2bc study run`` serves it to a person's page; ``r2bc study simulate`` walks simulated participants through
the same steps and answers.
"""

from __future__ import annotations

import secrets
from dataclasses import asdict, dataclass
from typing import Optional

from r2bc.session import Session
from r2bc.studio.study.design import order_of, participant_id
from r2bc.studio.study.folder import StudyFolder
from r2bc.studio.study.instruments import check_comment, check_sus, check_tlx
from r2bc.studio.study.plan import StudyPlan
from r2bc.tasks import get_task

PRACTICE = "practice"
"""The practice session's folder name (a condition may not take it)."""


@dataclass(frozen=True)
class Step:
    kind: str
    """consent | practice | teach | tlx | break | sus | comment | thanks | withdrawn"""
    condition: Optional[str] = None
    position: Optional[int] = None
    """1-based place of the condition in the participant's order."""
    mode: Optional[str] = None
    episodes: Optional[int] = None
    """Teaching steps: the episodes the session stops after (the plan's person-minutes)."""

    def to_json(self) -> dict:
        return asdict(self)


def plan_task(plan: StudyPlan):
    return get_task(plan.task if plan.agents is None else f"{plan.task}[agents={plan.agents}]")


def enroll(study: StudyFolder, plan: StudyPlan, simulated: bool = False, traits: Optional[dict] = None) -> dict:
    """The next participant (P01, P02, ...), given the next order of the counterbalancing and a key for their
    link. Nothing that names a person is asked or stored."""
    index = len(study.participants())
    record = {"id": participant_id(index), "index": index, "simulated": simulated, "status": "enrolled",
              "order": [plan.conditions[i].name for i in order_of(index, len(plan.conditions), plan.order)],
              "key": secrets.token_urlsafe(12)}
    if traits is not None:
        record["traits"] = traits
    study.save_participant(record)
    return record


def taught(folder, episodes: int) -> bool:
    """The session in ``folder`` holds its episodes and their refit and score are in (the studio's stop)."""
    progress = Session.progress_of(folder)
    return progress is not None and progress["demos"] >= episodes and \
        all(v in progress["scores"] for v in range(1, progress["refits_due"] + 1))


def practised(folder, episodes: int) -> bool:
    """Practice is not refit to the end: its episodes are enough."""
    progress = Session.progress_of(folder)
    return progress is not None and progress["demos"] >= episodes


class Walk:
    def __init__(self, study: StudyFolder, plan: StudyPlan, pid: str):
        self.study, self.plan, self.pid = study, plan, pid
        self.task = plan_task(plan)
        self.episodes = plan.episodes_per_condition(self.task.episode_seconds)

    @property
    def record(self) -> dict:
        record = self.study.participant(self.pid)
        if not record:
            raise KeyError(f"no participant {self.pid} in {self.study.folder}")
        return record

    def mode_of(self, condition: str) -> str:
        return next(c.mode for c in self.plan.conditions if c.name == condition)

    def turns_of(self, condition: str) -> str:
        """The condition's turn rule (the practice session's: its first condition's)."""
        order = self.record["order"]
        return next(c.turns for c in self.plan.conditions if c.name == (order[0] if condition == PRACTICE else condition))

    def steps(self) -> list[Step]:
        """Every step of this participant's walk, in order."""
        order, q = self.record["order"], self.plan.questionnaires
        steps = [Step("consent")]
        if self.plan.practice_episodes:  # on the first condition's mode: what comes first is what is practised
            steps.append(Step(PRACTICE, PRACTICE, mode=self.mode_of(order[0]), episodes=self.plan.practice_episodes))
        for position, name in enumerate(order, 1):
            steps.append(Step("teach", name, position, self.mode_of(name), self.episodes))
            if q.get("tlx"):
                steps.append(Step("tlx", name, position))
            if position < len(order) and self.plan.break_seconds > 0:
                steps.append(Step("break", name, position))
        steps += [Step(kind) for kind in ("sus", "comment") if q.get(kind)]
        return steps + [Step("thanks")]

    def done(self, step: Step) -> bool:
        if step.kind in (PRACTICE, "teach"):
            done = practised if step.kind == PRACTICE else taught
            return done(self.study.session_folder(self.pid, step.condition), step.episodes)
        if step.kind == "thanks":
            return False
        return self.study.answered(self.pid, step.kind, step.condition)

    def current(self) -> Step:
        if self.record["status"] == "withdrawn":
            return Step("withdrawn")
        return next(step for step in self.steps() if not self.done(step))

    def next_teaching(self) -> Optional[Step]:
        """The teaching step the participant reaches once the steps they answer on the page (consent, questions,
        a break) are done; None where a questionnaire of the end, or nothing, comes first."""
        steps, step = self.steps(), self.current()
        if step.kind not in ("consent", "tlx", "break"):
            return None
        for later in steps[steps.index(step) + 1:]:
            if later.kind in (PRACTICE, "teach"):
                return later
            if later.kind not in ("tlx", "break"):
                return None
        return None

    def progress(self) -> dict:
        """Where the participant is: the step, how many of the walk's steps are done, the next condition."""
        steps, step = self.steps(), self.current()
        finished = sum(self.done(s) for s in steps)
        upcoming = [s.condition for s in steps if s.kind == "teach" and not self.done(s) and s != step
                    and step.kind != "withdrawn"]
        return {"step": step.to_json(), "done": finished, "of": len(steps) - 1,
                "next_condition": step.condition if step.kind == "teach" else (upcoming[0] if upcoming else None)}

    def answer(self, kind: str, value=None, simulated: bool = False) -> Step:
        """Record the answer to the current step (which must be ``kind``), checked; the step after it."""
        step = self.current()
        if step.kind != kind:
            raise ValueError(f"{self.pid} is at {step.kind}" + (f" ({step.condition})" if step.condition else "")
                             + f", not at {kind}")
        record = self.study.record
        if kind == "consent":
            if value is not True:
                raise ValueError("consent is given by accepting the text (true)")
            record(self.pid, "consent", True, simulated=simulated)
        elif kind == "tlx":
            for item, v in check_tlx(value).items():
                record(self.pid, "tlx", v, step.condition, step.position, item, simulated=simulated)
        elif kind == "break":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < float("inf"):
                raise ValueError("a break's answer is the seconds it took")
            record(self.pid, "break", round(float(value), 1), step.condition, step.position, simulated=simulated)
        elif kind == "sus":
            for item, v in enumerate(check_sus(value), 1):
                record(self.pid, "sus", v, item=item, simulated=simulated)
        elif kind == "comment":
            record(self.pid, "comment", check_comment(value), simulated=simulated)
        else:
            raise ValueError(f"{kind} is not answered on the page: it is taught in the studio")
        step = self.current()
        if step.kind == "thanks" and self.record["status"] != "completed":
            self.study.save_participant({**self.record, "status": "completed"})
        return step

    def withdraw(self, by: str, reason: str = "") -> None:
        """Record a withdrawal (by the participant or the experimenter); everything recorded so far is kept."""
        record = self.record
        if record["status"] == "withdrawn":
            return
        step = self.current()
        self.study.record(self.pid, "withdrawal", {"by": by, "reason": reason[:500], "at": step.kind},
                          step.condition, step.position, simulated=record.get("simulated", False))
        self.study.save_participant({**record, "status": "withdrawn"})
