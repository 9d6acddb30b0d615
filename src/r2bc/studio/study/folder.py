"""A study's folder: its plan, each participant's record and sessions, and every answer, append-only.

    DIR/study.json                           the plan as read, the r2bc version, when the study began
    DIR/meta/schema.json                     what every table below holds (SCHEMA)
    DIR/participants/<id>/participant.json   the participant's order of conditions, traits if simulated, status
    DIR/participants/<id>/<condition>/       that condition's studio session (r2bc teach's folder; resumes)
    DIR/responses.jsonl                      one line per answer: consent, TLX items, SUS items, comments,
                                             breaks, withdrawals (nothing is ever deleted)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from r2bc import __version__
from r2bc.storage.files import append_line, read_manifest, repair_manifest, write_json
from r2bc.studio.study.plan import StudyPlan, plan_from

SCHEMA = {
    "format": "r2bc-study/1",
    "tables": {
        "responses.jsonl": {
            "participant": "anonymous id, P01, P02, ...",
            "condition": "the condition's name, or null for answers about the whole study (SUS, comment)",
            "position": "1-based place of the condition in the participant's order (null: not a condition)",
            "instrument": "consent | tlx | sus | comment | break | withdrawal",
            "item": "tlx: mental, physical, temporal, performance, effort, frustration; sus: 1-10; else null",
            "value": "tlx: 0-100 in steps of 5 (higher is worse); sus: 1-5; consent: true; comment: text",
            "simulated": "true where a simulated participant answered (r2bc study simulate)",
            "time": "Unix seconds when it was recorded",
        },
        "participants/<id>/participant.json": {
            "id": "P01, ...", "order": "the condition names in the order taught",
            "traits": "simulated participants: reaction_delay (s), stick_noise, attention (sticks at a time)",
            "status": "enrolled | completed | withdrawn", "simulated": "true or false",
        },
        "participants/<id>/<condition>/": "a studio session folder: meta/info.json describes its episode files",
        "report/responses.csv": "responses.jsonl as a table (the columns above)",
        "report/outcomes.csv": "participant, condition, position, simulated, person_minutes, demos, "
                               "normalized_score (the condition's last refit on the 50 evaluation episodes), "
                               "rtlx (raw TLX, the six subscales' mean)",
        "report/curves.csv": "participant, condition, person_minutes, demos, normalized_score: each refit's score",
    },
}


class StudyFolder:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        repair_manifest(self.responses_path)  # a line cut short by a crash: new answers start on their own line

    @property
    def responses_path(self) -> Path:
        return self.folder / "responses.jsonl"

    def begin(self, plan: StudyPlan) -> StudyPlan:
        """Create the folder for ``plan``, or check that an existing one holds the same plan."""
        path = self.folder / "study.json"
        if path.exists():
            if self.plan() != plan:
                raise ValueError(f"{self.folder} holds a study with another plan; use another folder")
            return plan
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json(self.folder / "meta" / "schema.json", SCHEMA)
        write_json(path, {"format": SCHEMA["format"], "r2bc_version": __version__, "created": time.time(),
                          "plan": plan.to_json()})
        return plan

    def plan(self) -> StudyPlan:
        path = self.folder / "study.json"
        if not path.exists():
            raise FileNotFoundError(f"{self.folder} is not a study folder (no study.json)")
        saved = json.loads(path.read_text())["plan"]
        # a plan saved before joint conditions needed gamepads ran with the keyboard allowed: read it so
        return plan_from({"joint_gamepads": False, **saved}, str(path))

    def participant_path(self, pid: str) -> Path:
        return self.folder / "participants" / pid / "participant.json"

    def participant(self, pid: str) -> dict:
        path = self.participant_path(pid)
        return json.loads(path.read_text()) if path.exists() else {}

    def participants(self) -> list[dict]:
        return [json.loads(p.read_text()) for p in sorted((self.folder / "participants").glob("*/participant.json"))]

    def save_participant(self, record: dict) -> None:
        write_json(self.participant_path(record["id"]), record)

    def session_folder(self, pid: str, condition: str) -> Path:
        return self.folder / "participants" / pid / condition

    def record(self, participant: str, instrument: str, value, condition=None, position=None, item=None,
               simulated: bool = False) -> None:
        append_line(self.responses_path, {"participant": participant, "condition": condition, "position": position,
                                           "instrument": instrument, "item": item, "value": value,
                                           "simulated": simulated, "time": time.time()})

    def responses(self) -> list[dict]:
        return read_manifest(self.responses_path) if self.responses_path.exists() else []

    def answered(self, participant: str, instrument: str, condition=None) -> bool:
        return any(r["participant"] == participant and r["instrument"] == instrument and r["condition"] == condition
                   for r in self.responses())
