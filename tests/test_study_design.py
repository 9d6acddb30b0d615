"""The study kit's plan, design and questionnaires: what a lab's plan file may say, counterbalanced orders,
NASA-TLX and SUS scored as their authors define them."""

import json
from itertools import permutations

import pytest

from r2bc.studio.study.design import balanced_latin_square, order_of, participant_id
from r2bc.studio.study.instruments import check_sus, check_tlx, raw_tlx, sus_score
from r2bc.studio.study.plan import plan_from, read_plan

PLAN = {"task": "navigation", "conditions": [{"name": "round-robin", "mode": "round-robin"},
                                            {"name": "joint", "mode": "joint"}], "minutes_per_condition": 3}


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_the_balanced_latin_square_puts_every_condition_in_every_position_and_after_every_other(n):
    orders = balanced_latin_square(n)
    assert len(orders) == (n if n % 2 == 0 else 2 * n)
    for position in range(n):  # each condition equally often in each position
        counts = [sum(order[position] == c for order in orders) for c in range(n)]
        assert len(set(counts)) == 1, counts
    pairs = [(a[i], a[i + 1]) for a in orders for i in range(n - 1)]  # each ordered pair equally often
    counts = [pairs.count(p) for p in permutations(range(n), 2)]
    assert len(set(counts)) == 1, counts


def test_orders_are_dealt_in_turn_and_ids_name_no_one():
    assert [order_of(i, 2) for i in range(4)] == [[0, 1], [1, 0], [0, 1], [1, 0]]
    assert order_of(3, 3, "as-listed") == [0, 1, 2]
    assert [participant_id(i) for i in (0, 9, 11)] == ["P01", "P10", "P12"]


def test_a_plan_is_read_from_json_or_toml_and_bad_settings_are_one_line(tmp_path):
    (tmp_path / "plan.json").write_text(json.dumps(PLAN))
    plan = read_plan(tmp_path / "plan.json")
    assert [c.mode for c in plan.conditions] == ["round-robin", "joint"] and plan.order == "balanced-latin-square"
    assert plan.episodes_per_condition(10.0) == 18
    (tmp_path / "plan.toml").write_text('task = "navigation"\nminutes_per_condition = 2\n[[conditions]]\n'
                                        'name = "rr"\nmode = "round-robin"\n[[conditions]]\nname = "jbc"\n'
                                        'mode = "joint"\n')
    assert read_plan(tmp_path / "plan.toml").conditions[1].mode == "joint"
    assert plan.joint_gamepads and "two gamepads" in plan.consent  # the keyboard cannot drive every robot at once
    assert plan.effect_sizes == (0.5, 0.8, 1.2)
    assert plan_from({**PLAN, "effect_sizes": [0.6]}).effect_sizes == (0.6,)
    for change, message in [({"conditions": PLAN["conditions"][:1]}, "conditions: Tuple should have at least 2 items"),
                            ({"minutes_per_condition": 0}, "minutes_per_condition"),
                            ({"order": "random"}, "order: Input should be 'balanced-latin-square' or 'as-listed'"),
                            ({"conditions": [{"name": "a", "mode": "solo"}, {"name": "b", "mode": "joint"}]}, "mode"),
                            ({"conditions": [{"name": "a", "mode": "watch"}, {"name": "b", "mode": "joint"}]},
                             "never refit"),
                            ({"conditions": [{"name": "practice", "mode": "round-robin"}, {"name": "b", "mode": "joint"}]},
                             "practice names"),
                            ({"questionnaires": {"tlx": "yes"}}, "questionnaires"),
                            ({"consent": "Teach with the keyboard."}, "taught with gamepads"),
                            ({"joint_gamepads": "yes"}, "joint_gamepads: Input should be a valid boolean"),
                            ({"effect_sizes": [0.5, -1]}, r"effect_sizes\[1\]: Input should be greater than 0"),
                            ({"effect_sizes": []}, "effect_sizes: Tuple should have at least 1 item"),
                            ({"participants": ["Alice"]}, r"unknown setting participants \(the plan takes task, conditions, minutes_per_condition, title"),
                            ({"conditions": [{"name": "a", "mode": "round-robin", "turn": "uncertainty"}, {"name": "b", "mode": "joint"}]},
                             r"unknown setting conditions\[0\].turn \(a condition takes name, mode, turns\)"),
                            ({"minutes_per_condition": "5"}, "minutes_per_condition: Input should be a valid number"),
                            ({"practice_episodes": True}, "practice_episodes: Input should be a valid integer")]:
        (tmp_path / "bad.json").write_text(json.dumps({**PLAN, **change}))
        with pytest.raises(ValueError, match=message):
            read_plan(tmp_path / "bad.json")


def test_tlx_and_sus_are_scored_as_their_authors_define_them():
    tlx = check_tlx({"mental": 70, "physical": 10, "temporal": 55, "performance": 25, "effort": 60, "frustration": 40})
    assert raw_tlx(tlx) == pytest.approx(260 / 6)
    for bad in ({"mental": 72}, {"mental": 105}, {"mental": "high"}):
        with pytest.raises(ValueError, match="TLX"):
            check_tlx({**tlx, **bad})
    for bad in (None, [70, 10], "70"):  # once an AttributeError: the study server's answer route gave HTTP 500
        with pytest.raises(ValueError, match="TLX answers are an object"):
            check_tlx(bad)
    assert sus_score(check_sus([5, 1] * 5)) == 100.0 and sus_score([1, 5] * 5) == 0.0
    assert sus_score([4, 2, 4, 2, 4, 2, 4, 2, 4, 2]) == 75.0  # Brooke: odd - 1, 5 - even, x 2.5
    with pytest.raises(ValueError, match="SUS item 3"):
        check_sus([3, 3, 6, 3, 3, 3, 3, 3, 3, 3])


def _study(tmp_path, **change):
    from r2bc.studio.study.folder import StudyFolder
    from r2bc.studio.study.plan import plan_from

    plan = plan_from({**PLAN, **change})
    study = StudyFolder(tmp_path / "study")
    study.begin(plan)
    return study, plan


def test_the_walk_is_the_folder_and_answers_out_of_turn_are_refused(tmp_path):
    from r2bc.studio.study.folder import StudyFolder
    from r2bc.studio.study.plan import plan_from
    from r2bc.studio.study.walk import Walk, enroll

    study, plan = _study(tmp_path)
    first, second = enroll(study, plan), enroll(study, plan)
    assert (first["id"], second["id"]) == ("P01", "P02") and second["order"] == ["joint", "round-robin"]
    assert set(first) == {"id", "index", "simulated", "status", "order", "key"}  # nothing that names a person
    walk = Walk(study, plan, "P01")
    assert [s.kind for s in walk.steps()] == ["consent", "practice", "teach", "tlx", "break", "teach", "tlx", "sus",
                                              "comment", "thanks"]
    assert walk.steps()[1].mode == "round-robin" and walk.steps()[2].episodes == 18  # practice: the first mode
    with pytest.raises(ValueError, match="P01 is at consent, not at tlx"):
        walk.answer("tlx", {})
    with pytest.raises(ValueError, match="accepting"):
        walk.answer("consent", "maybe")
    assert walk.answer("consent", True).kind == "practice"
    with pytest.raises(ValueError, match="taught in the studio"):
        walk.answer("practice", None)
    # the same folder, read again (a restarted server): the same step; a withdrawal keeps every answer
    again = Walk(StudyFolder(study.folder), plan, "P01")
    assert again.current().kind == "practice" and again.progress()["next_condition"] == "round-robin"
    again.withdraw("participant", "tired")
    assert again.current().kind == "withdrawn" and study.participant("P01")["status"] == "withdrawn"
    assert again.progress()["next_condition"] is None
    kinds = [(r["instrument"], r["value"]) for r in study.responses()]
    assert kinds == [("consent", True), ("withdrawal", {"by": "participant", "reason": "tired", "at": "practice"})]
    with pytest.raises(ValueError, match="another plan"):
        study.begin(plan_from({**PLAN, "minutes_per_condition": 5}))


def partial_copy(folder, to):
    """A copy of a one-participant study folder as a study halfway: P01 has taught its first condition (its
    TLX answered), not the second; P02 is enrolled and has not begun (the state that once made report fail)."""
    import shutil

    from r2bc.studio.study.folder import StudyFolder
    from r2bc.studio.study.walk import Walk, enroll

    shutil.copytree(folder, to)
    study = StudyFolder(to)
    plan = study.plan()
    first, second = study.participant("P01")["order"]
    shutil.rmtree(study.session_folder("P01", second))
    lines = [line for line in (to / "responses.jsonl").read_text().splitlines()
             if json.loads(line)["condition"] != second and json.loads(line)["instrument"] not in ("sus", "comment")]
    (to / "responses.jsonl").write_text("\n".join(lines) + "\n")
    study.save_participant({**study.participant("P01"), "status": "enrolled"})
    enroll(study, plan)
    assert Walk(study, plan, "P01").current().condition == second
    return to


@pytest.mark.slow
def test_power_is_the_plans_effect_at_the_reports_holm_level():
    """Simulated Wilcoxon power against the t-test's exact power (noncentral t) for normal differences: the
    signed-rank test's efficiency is 3/pi = 0.955 there, so it lands a little below, never above by more than noise."""
    from scipy import stats as st

    from r2bc.studio.study.report import power

    alpha = 0.05 / 8
    table = power(0.8, alpha, sizes=(12, 24, 36), reps=4000).set_index("participants").power
    for n in (12, 24, 36):
        t_crit = st.t.ppf(1 - alpha / 2, n - 1)
        t_power = st.nct.sf(t_crit, n - 1, 0.8 * n**0.5)
        assert t_power - 0.12 < table[n] < t_power + 0.03, (n, table[n], t_power)
    assert table.is_monotonic_increasing
    assert power(0.8, 0.05, sizes=(24,)).power[0] > table[24]  # the unadjusted level overstates it


def test_simulated_participants_walk_the_plan_and_the_report_reads_the_folder(tmp_path):
    """r2bc study simulate and report from the command line, on a plan small enough for the suite: one
    participant, then a rerun with two adds the second and redoes nothing; one episode per condition."""
    import csv
    import subprocess
    import sys

    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({**PLAN, "minutes_per_condition": 0.17, "practice_episodes": 0, "break_seconds": 5}))
    folder = tmp_path / "study"

    def r2bc(*args):
        done = subprocess.run([sys.executable, "-m", "r2bc.cli", "study", *args], capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stdout + done.stderr
        return done.stdout

    r2bc("simulate", str(folder), "--plan", str(plan), "--participants", "1")
    responses = (folder / "responses.jsonl").read_text().splitlines()
    assert len(responses) == 1 + 12 + 1 + 10 + 1  # consent, 2 x TLX, a break, SUS, a comment
    assert all(json.loads(line)["simulated"] for line in responses)
    halfway = partial_copy(folder, tmp_path / "halfway")  # P01 through its first condition, P02 not begun
    r2bc("report", str(halfway))
    partial = (halfway / "report" / "report.md").read_text()
    assert "A partial report" in partial and "P01, P02" in partial and "| round-robin | 0 |" in partial
    assert "## Withdrawals" not in partial
    out = r2bc("simulate", str(folder), "--plan", str(plan), "--participants", "2")
    assert "P01" not in out and "P02" in out  # resumed: the first is done
    assert len((folder / "responses.jsonl").read_text().splitlines()) == 2 * 25
    r2bc("report", str(folder))
    with open(folder / "report" / "outcomes.csv") as f:
        outcomes = list(csv.DictReader(f))
    assert [(o["participant"], o["condition"], o["position"]) for o in outcomes] == [
        ("P01", "round-robin", "1"), ("P01", "joint", "2"), ("P02", "joint", "1"), ("P02", "round-robin", "2")]
    assert all(o["simulated"] == "True" and o["demos"] == "1" for o in outcomes)
    report = (folder / "report" / "report.md").read_text()
    assert "Every answer and demonstration here is simulated" in report and "Wilcoxon" in report
    assert "α = 0.05 / 8 = 0.00625" in report and "| power at d_z = 0.8 |" in report  # Holm's level, the plan's effects
    assert (folder / "report" / "power.png").stat().st_size > 10_000
    assert (folder / "report" / "conditions.png").stat().st_size > 10_000
    schema = json.loads((folder / "meta" / "schema.json").read_text())
    assert set(schema["tables"]) >= {"responses.jsonl", "report/outcomes.csv", "report/curves.csv"}
