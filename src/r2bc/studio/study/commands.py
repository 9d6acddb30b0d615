"""``r2bc study simulate`` and ``r2bc study report``: a plan's study with simulated participants, and the report
of a study folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from r2bc.options import option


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
