"""Simulated participants: a plan's whole study, unattended, through the studio's own messages.

Each simulated participant is the task's expert behind a simulated person (r2bc.demonstrators.Imperfections)
with traits drawn, per participant, from stated distributions (TRAITS). For each condition, in the
participant's counterbalanced order, it teaches a studio session over the page's websocket — the same
``r2bc teach`` a person's page talks to, at full speed — for the plan's person-minutes (whole episodes of the
task's episode time), then answers NASA-TLX from the workload model (``tlx_answers``); at the end SUS and a
comment — the walk a person's page takes in ``r2bc study run`` (r2bc.studio.study.walk: consent, practice,
the conditions, their questionnaires, the breaks). Every answer is marked simulated. The walk is the folder's
state, so a killed simulation resumes where it stopped.

Workload model (stated, not measured: it is what the power analysis assumes). A participant drives ``sticks``
sticks at once (1 in round-robin, N in joint). Each TLX subscale is a base, plus a rise per extra stick, plus
the participant's reaction delay and stick noise where they bear on it, plus Gaussian noise (sd 8), rounded to
steps of 5 and clipped to 0-100: mental 25 + 15 (sticks - 1) + 40 delay; physical 10 + 8 (sticks - 1);
temporal 30 + 10 (sticks - 1) + 40 delay; performance 100 (1 - score) (the team's score after teaching);
effort 30 + 12 (sticks - 1); frustration 15 + 10 (sticks - 1) + 200 noise.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np

from r2bc.demonstrators import DemonstratorSpec, Imperfections
from r2bc.options import ServerOptions
from r2bc.session import Session, SessionConfig
from r2bc.studio.study.design import participant_id
from r2bc.studio.study.folder import StudyFolder
from r2bc.studio.study.instruments import SUS, TLX
from r2bc.studio.study.plan import StudyPlan
from r2bc.studio.study.walk import PRACTICE, Walk, enroll, plan_task
from r2bc.studio.timing import StudioOptions
from r2bc.tasks import get_task

#: Per-participant traits, drawn from a generator seeded by (the study's seed, the participant's index).
TRAITS = {
    "reaction_delay": "uniform 0.1-0.3 s (people react in about 0.2-0.3 s)",
    "stick_noise": "uniform 0.02-0.08 (stick units: full deflection is 1)",
    "attention": "2 sticks at a time (probability 0.6) or 3 (0.4), shifting every 2 s, in joint teaching",
}


def draw_traits(index: int, seed: int = 0) -> dict:
    g = np.random.default_rng([seed, index])
    return {"reaction_delay": round(float(g.uniform(0.1, 0.3)), 3), "stick_noise": round(float(g.uniform(0.02, 0.08)), 3),
            "attention": int(g.choice([2, 3], p=[0.6, 0.4]))}


def tlx_answers(traits: dict, sticks: int, score: float, g: np.random.Generator) -> dict:
    """The workload model (module docstring): six subscales, 0-100 in steps of 5."""
    extra, delay, noise = sticks - 1, traits["reaction_delay"], traits["stick_noise"]
    score = score if math.isfinite(score) else 0.0
    means = {"mental": 25 + 15 * extra + 40 * delay, "physical": 10 + 8 * extra,
             "temporal": 30 + 10 * extra + 40 * delay, "performance": 100 * (1 - score),
             "effort": 30 + 12 * extra, "frustration": 15 + 10 * extra + 200 * noise}
    return {k: int(np.clip(5 * round((means[k] + g.normal(0, 8)) / 5), 0, 100)) for k, *_ in TLX}


def sus_answers(g: np.random.Generator) -> list[int]:
    """SUS from a participant who finds the studio fairly usable (about 70): positive items around 4, negative
    around 2, each answer 1-5."""
    return [int(np.clip(round(g.normal(4 if i % 2 == 0 else 2, 0.7)), 1, 5)) for i in range(len(SUS))]


async def _teach(folder, plan: StudyPlan, mode: str, seed: int, traits: dict, episodes: int,
                 turns: str = "round-robin") -> Session:
    from r2bc.studio.commands import serve  # the studio extra (FastAPI, uvicorn, websockets)

    imperfections = Imperfections(reaction_delay=traits["reaction_delay"], stick_noise=traits["stick_noise"],
                                  attention=traits["attention"] if mode == "joint" else 0, seed=seed)
    task = plan.task if plan.agents is None else f"{plan.task}[agents={plan.agents}]"
    session = Session(folder, SessionConfig(task=get_task(task).name, mode=mode, seed=seed,
                                            demonstrator=DemonstratorSpec("expert", imperfections), turns=turns))
    if session.demos < episodes:
        await serve(session, StudioOptions(countdown=0.0, speed=0.0, stop_after=episodes),
                    ServerOptions(host="127.0.0.1", port=0))
    return Session.open(folder)


def final_score(session: Session) -> float:
    """The normalized score of the session's last refit (NaN before any)."""
    return session.scores[max(session.scores)]["normalized_score"] if session.scores else math.nan


def simulate(folder, plan: StudyPlan, participants: int, seed: int = 0, log=print) -> StudyFolder:
    """Walk ``participants`` simulated participants through ``plan`` into ``folder`` (resumes): the walk of
    ``r2bc study run`` (r2bc.studio.study.walk), every answer marked simulated."""
    study = StudyFolder(folder)
    study.begin(plan)
    if any(not r.get("simulated") for r in study.participants()):
        raise ValueError(f"{folder} holds participants who are people; simulate into a folder of its own")
    task = plan_task(plan)
    for index in range(participants):
        pid = participant_id(index)
        if not study.participant(pid):
            enroll(study, plan, simulated=True, traits=draw_traits(index, seed))
        walk = Walk(study, plan, pid)
        traits = walk.record["traits"]
        while (step := walk.current()).kind not in ("thanks", "withdrawn"):
            g = np.random.default_rng([seed, index, 2, step.position or 0, hash_kind(step.kind)])
            if step.kind in (PRACTICE, "teach"):
                log(f"{pid}: {step.condition}" + (f" ({step.position}/{len(walk.record['order'])})"
                                                 if step.position else "")
                    + f", {step.episodes} episodes ({step.episodes * task.episode_seconds / 60:.1f} person-minutes)")
                asyncio.run(_teach(study.session_folder(pid, step.condition), plan, step.mode,
                                   index if step.kind == "teach" else 10_000 + index, traits, step.episodes,
                                   walk.turns_of(step.condition)))
            elif step.kind == "consent":
                walk.answer("consent", True, simulated=True)
            elif step.kind == "tlx":
                sticks = task.n_agents if walk.mode_of(step.condition) == "joint" else 1
                session = Session.open(study.session_folder(pid, step.condition))
                walk.answer("tlx", tlx_answers(traits, sticks, final_score(session), g), simulated=True)
            elif step.kind == "break":
                walk.answer("break", plan.break_seconds, simulated=True)
            elif step.kind == "sus":
                walk.answer("sus", sus_answers(g), simulated=True)
            elif step.kind == "comment":
                walk.answer("comment", "(simulated participant: no comment)", simulated=True)
    return study


def hash_kind(kind: str) -> int:
    """A stable number per step kind (Python's hash of a string changes between runs)."""
    return sum(ord(c) * 31 ** i for i, c in enumerate(kind)) % 1_000_003
