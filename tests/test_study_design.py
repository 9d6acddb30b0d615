"""The study kit's plan, design and questionnaires: what a lab's plan file may say, counterbalanced orders,
NASA-TLX and SUS scored as their authors define them."""

import json
from itertools import permutations

import pytest

from r2bc.studio.study.design import balanced_latin_square, order_of, participant_id
from r2bc.studio.study.instruments import check_sus, check_tlx, raw_tlx, sus_score
from r2bc.studio.study.plan import read_plan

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
                                        'name = "rr"\nmode = "round-robin"\n[[conditions]]\nname = "watch"\n'
                                        'mode = "watch"\n')
    assert read_plan(tmp_path / "plan.toml").conditions[1].mode == "watch"
    for change, message in [({"conditions": PLAN["conditions"][:1]}, "at least two"),
                            ({"minutes_per_condition": 0}, "minutes_per_condition"),
                            ({"order": "random"}, "order must be one of"),
                            ({"conditions": [{"name": "a", "mode": "solo"}, {"name": "b", "mode": "joint"}]}, "mode"),
                            ({"questionnaires": {"tlx": "yes"}}, "questionnaires"),
                            ({"participants": ["Alice"]}, "unknown setting")]:
        (tmp_path / "bad.json").write_text(json.dumps({**PLAN, **change}))
        with pytest.raises(ValueError, match=message):
            read_plan(tmp_path / "bad.json")


def test_tlx_and_sus_are_scored_as_their_authors_define_them():
    tlx = check_tlx({"mental": 70, "physical": 10, "temporal": 55, "performance": 25, "effort": 60, "frustration": 40})
    assert raw_tlx(tlx) == pytest.approx(260 / 6)
    for bad in ({"mental": 72}, {"mental": 105}, {"mental": "high"}):
        with pytest.raises(ValueError, match="TLX"):
            check_tlx({**tlx, **bad})
    assert sus_score(check_sus([5, 1] * 5)) == 100.0 and sus_score([1, 5] * 5) == 0.0
    assert sus_score([4, 2, 4, 2, 4, 2, 4, 2, 4, 2]) == 75.0  # Brooke: odd - 1, 5 - even, x 2.5
    with pytest.raises(ValueError, match="SUS item 3"):
        check_sus([3, 3, 6, 3, 3, 3, 3, 3, 3, 3])
