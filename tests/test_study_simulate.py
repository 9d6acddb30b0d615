"""r2bc study simulate and report: simulated participants through the studio's own messages, every answer
kept and marked, a killed study resumes, and the report's tables, tests and figures."""

import json

import pandas as pd
import pytest

from r2bc.cli import main
from r2bc.studio.study.folder import StudyFolder

pytestmark = pytest.mark.slow
PLAN = {"task": "navigation", "conditions": [{"name": "rr", "mode": "round-robin"}, {"name": "joint", "mode": "joint"}],
        "minutes_per_condition": 0.5, "practice_episodes": 0}


def test_simulated_participants_teach_both_conditions_answer_and_are_reported(tmp_path):
    (tmp_path / "plan.json").write_text(json.dumps(PLAN))
    folder = tmp_path / "study"
    assert main(["study", "simulate", str(folder), "--plan", str(tmp_path / "plan.json"), "--participants", "2"]) == 0
    study = StudyFolder(folder)
    people = study.participants()
    assert [p["order"] for p in people] == [["rr", "joint"], ["joint", "rr"]]  # counterbalanced
    assert all(p["simulated"] and p["status"] == "completed" for p in people)
    answers = study.responses()
    assert all(r["simulated"] for r in answers)
    for pid in ("P01", "P02"):
        mine = [r for r in answers if r["participant"] == pid]
        assert [r["instrument"] for r in mine].count("tlx") == 12 and [r["instrument"] for r in mine].count("sus") == 10
        assert all(0 <= r["value"] <= 100 and r["value"] % 5 == 0 for r in mine if r["instrument"] == "tlx")
    # a rerun (as after a kill) teaches and asks nothing again
    assert main(["study", "simulate", str(folder), "--plan", str(tmp_path / "plan.json"), "--participants", "2"]) == 0
    assert len(study.responses()) == len(answers)
    assert main(["study", "report", str(folder)]) == 0
    outcomes = pd.read_csv(folder / "report" / "outcomes.csv")
    assert len(outcomes) == 4 and set(outcomes.condition) == {"rr", "joint"}
    assert (outcomes.person_minutes == 0.5).all() and outcomes.normalized_score.notna().all()
    report = (folder / "report" / "report.md").read_text()
    assert "simulated" in report and "Wilcoxon" in report and "Power" in report
    assert (folder / "report" / "learning_curves.png").stat().st_size > 10_000
    assert json.loads((folder / "meta" / "schema.json").read_text())["format"] == "r2bc-study/1"
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**PLAN, "minutes_per_condition": 1}))
    assert main(["study", "simulate", str(folder), "--plan", str(other), "--participants", "2"]) == 2  # another plan
