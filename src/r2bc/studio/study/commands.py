"""``r2bc study run``, ``r2bc study simulate`` and ``r2bc study report``: a plan's study with people at their
pages, or with simulated participants, and the report of a study folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from r2bc.options import ServerOptions, group, option


@dataclass(frozen=True)
class StudyRunOptions:
    """run a plan's study with people: the experimenter's page and a page per participant (resumes)"""

    folder: str = option(None, "the study folder", positional=True)
    plan: str = option(None, "the plan file (.json or .toml); a study folder that has one keeps it")
    server: ServerOptions = group(ServerOptions)
    speed: float = option(1.0, "simulated seconds per second in the studio: 1 real time, 0.5 slow motion")
    countdown: float = option(3.0, "seconds of 3-2-1 before each episode")


@dataclass(frozen=True)
class StudySimulateOptions:
    """run a plan's study with simulated participants (resumes)"""

    folder: str = option(None, "the study folder", positional=True)
    plan: str = option(None, "the plan file (.json or .toml)", required=True)
    participants: int = option(12, "simulated participants")
    seed: int = option(0, "draws the participants' traits and answers")


@dataclass(frozen=True)
class StudyReportOptions:
    """the report of a study folder: tables, paired tests, questionnaires, figures, power"""

    folder: str = option(None, "the study folder", positional=True)


def run_simulate(options: StudySimulateOptions) -> None:
    from r2bc.studio.study.plan import read_plan
    from r2bc.studio.study.simulate import simulate

    if options.participants < 1:
        raise ValueError(f"--participants must be >= 1, got {options.participants}")
    simulate(Path(options.folder), read_plan(Path(options.plan)), options.participants, options.seed)
    print(f"study {options.folder}: {options.participants} simulated participants; r2bc study report "
          f"{options.folder} writes the report")


def run_report(options: StudyReportOptions) -> None:
    from r2bc.studio.study.report import write_report

    print(f"report: {write_report(Path(options.folder), command=f'r2bc study report {options.folder}')}")


def run_study(options: StudyRunOptions) -> None:
    import asyncio
    import logging
    import sys

    from r2bc.processes import run_as_live_loop, stop_reason
    from r2bc.studio.study.folder import StudyFolder
    from r2bc.studio.study.plan import read_plan
    from r2bc.studio.study.walk import plan_task

    if options.speed <= 0:
        raise ValueError(f"--speed must be > 0 (a person drives in real time or slow motion), got {options.speed}")
    study = StudyFolder(Path(options.folder))
    if options.plan:
        plan = study.begin(read_plan(Path(options.plan)))
    elif (study.folder / "study.json").exists():
        plan = study.plan()
    else:
        raise ValueError(f"{options.folder} is not a study folder yet: give its plan (--plan PLAN)")
    if any(r.get("simulated") for r in study.participants()):
        raise ValueError(f"{options.folder} holds simulated participants (r2bc study simulate); run people in a "
                         "folder of their own")
    try:
        from r2bc.studio.commands import check_expert
        from r2bc.studio.study.server import StudyServer
        from r2bc.web.launch import announce
    except ImportError as exc:
        raise ValueError(f"the study needs the studio extra ({exc.name} is missing): pip install -e '.[studio]'") \
            from None
    check_expert(plan_task(plan), None, False)  # the teams are scored against the task's expert
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    for name in ("r2bc.studio", "r2bc.web"):
        logging.getLogger(name).setLevel(logging.WARNING)
    run_as_live_loop()  # people teach here: their ticks come first
    if options.countdown < 0:
        raise ValueError(f"--countdown must be >= 0, got {options.countdown}")
    server = StudyServer(study, plan, options.server, options.speed, options.countdown)

    def ready(s):
        done = sum(r["status"] != "enrolled" for r in study.participants())
        announce(options.server.host, f"r2bc study: {plan.title} ({plan.task}; "
                 f"{', '.join(c.name for c in plan.conditions)}), folder {study.folder}; "
                 f"{len(study.participants())} participants so far ({done} finished or withdrawn)",
                 f"{s.origin}/?token={s.token}", "anyone on this network who has a link can\nopen it. Give the "
                 "experimenter's link to no one; each participant gets their own.", options.server.open)
        print("The experimenter's page enrols each participant and gives their link (open it on the participant's "
              "screen). Ctrl-C stops; the same command resumes everyone where they were.", flush=True)

    try:
        asyncio.run(server.run(on_ready=ready))
    except KeyboardInterrupt as stop:
        why = f" ({stop_reason(stop)})" if stop_reason(stop) else ""
        print(f"\nr2bc study: stopped{why}; everything recorded is in {study.folder}. Rerun the same command to go on.",
              file=sys.stderr)
