"""Turn rules and several teachers (r2bc.turns): who is taught next, and by whom."""

import pytest
import torch

from r2bc.buffer import Buffers
from r2bc.demonstrators import Demonstrator, ExpertDemonstrator, Imperfections, SimulatedPerson
from r2bc.engine import run_alone
from r2bc.methods import Context, MethodState, get_method
from r2bc.testing.literal_turns import literal_uncertainty
from r2bc.turns import NeedSchedule, TeacherSchedule, bootstrap, check_rule, most_in_need, schedule_of, seat_drives

FAST = dict(hidden=(32, 32))


def _teach(ctx, schedule, target):
    team, state = ctx.new_team("decentralized"), ctx.start()
    while state.demos < target:
        state = run_alone(ctx.task, schedule.steps(ctx, state, team, target))
    return team, state


def test_the_most_needy_agent_is_taught_and_ties_go_round_robin():
    need = torch.tensor([[0.1, 0.5, 0.2], [0.3, 0.3, 0.3], [0.3, 0.1, 0.3]])
    assert most_in_need(need, torch.tensor([0, 0, 0])).tolist() == [1, 1, 2]
    assert most_in_need(need, torch.tensor([2, 1, 2])).tolist() == [1, 2, 0]


def test_seats_cover_every_agent_once_per_round():
    assert [seat_drives(3, 2, e) for e in range(4)] == [[0, 1], [2, -1], [0, 1], [2, -1]]
    assert [seat_drives(3, 1, e) for e in range(3)] == [[0], [1], [2]]  # one teacher: round-robin
    assert [seat_drives(6, 3, e) for e in range(2)] == [[0, 1, 2], [3, 4, 5]]
    with pytest.raises(ValueError, match="between 1 and the number of agents"):
        seat_drives(2, 3, 0)


def test_each_member_draws_its_own_share_of_the_demonstrated_steps():
    keep = torch.zeros(2, 3, 50, 2, dtype=torch.bool)
    keep[:, :, :40, 0] = True
    buffer = Buffers(torch.randn(2, 3, 50, 2, 4), torch.randn(2, 3, 50, 2, 1), keep)
    shares = bootstrap(buffer, [0, 1], 3, draw=0)
    assert shares.keep.shape == (6, 3, 50, 2)
    assert not (shares.keep & ~keep.repeat_interleave(3, 0)).any()  # only what was demonstrated
    fraction = shares.keep.float().sum() / keep.repeat_interleave(3, 0).float().sum()
    assert 0.58 < fraction < 0.68  # 1 - 1/e of it
    assert not torch.equal(shares.keep[0], shares.keep[1])  # members differ
    assert torch.equal(bootstrap(buffer, [0, 1], 3, draw=0).keep, shares.keep)  # and are reproducible
    assert not torch.equal(bootstrap(buffer, [0, 1], 3, draw=1).keep, shares.keep)  # each refit draws afresh
    alone = bootstrap(Buffers(buffer.obs[1:], buffer.label[1:], keep[1:]), [1], 3, draw=0)
    assert torch.equal(alone.keep, shares.keep[3:])  # a seed's draws do not depend on the seeds beside it


def test_round_robin_through_the_need_schedule_is_r2bc(nav, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0, 1], budget=6, **FAST)
    _, mine = _teach(ctx, NeedSchedule(ctx, "round-robin"), 6)
    _, theirs = _teach(ctx, get_method("r2bc"), 6)
    assert torch.equal(mine.buffer.obs, theirs.buffer.obs) and torch.equal(mine.buffer.label, theirs.buffer.label)


class _Still(Demonstrator):
    name = "still"

    def act(self, obs, drives):
        return torch.zeros(*obs.shape[:-1], 2)


def test_one_teacher_is_r2bc_and_each_seat_labels_only_its_own_robot(nav, nav_expert):
    person = lambda: SimulatedPerson(ExpertDemonstrator(nav_expert), nav, Imperfections(reaction_delay=0.2, seed=0))
    ctx = Context(nav, person(), [0, 1], budget=6, **FAST)
    _, alone = _teach(ctx, TeacherSchedule([person()]), 6)
    _, r2bc = _teach(ctx, get_method("r2bc"), 6)
    assert torch.equal(alone.buffer.obs, r2bc.buffer.obs) and torch.equal(alone.buffer.label, r2bc.buffer.label)

    ctx = Context(nav, ExpertDemonstrator(nav_expert), [0], budget=6, **FAST)
    _, two = _teach(ctx, TeacherSchedule([ExpertDemonstrator(nav_expert), _Still()]), 6)
    taught = two.buffer.keep.any(2)[0]  # [episodes, agents]
    assert taught.tolist() == [[True, True, False], [False, False, True]] * 2  # a round is 2 episodes
    label = two.buffer.label[0]
    seat_one = label[0, :, 1][two.buffer.keep[0, 0, :, 1]]
    assert seat_one.abs().sum() == 0  # agent 1 is seat 1's: the still teacher's labels, nobody else's
    assert label[0, :, 0][two.buffer.keep[0, 0, :, 0]].abs().sum() > 0  # agent 0 is the expert's
    assert label[1, :, 2][two.buffer.keep[0, 1, :, 2]].abs().sum() > 0  # agent 2, episode 1: seat 0, the expert
    assert two.demos == 6 and two.round == 2 and two.fits == 2


@pytest.mark.slow
def test_the_batched_uncertainty_rule_chooses_as_the_literal_loop(nav, nav_demonstrator):
    ctx = Context(nav, nav_demonstrator, [0, 1], budget=9, **FAST)
    schedule = NeedSchedule(ctx, "uncertainty")
    _, state = _teach(ctx, schedule, 9)
    batched = state.buffer.keep.any(2)  # [S, episodes, agents]
    for i, seed in enumerate(ctx.seeds):
        lit = literal_uncertainty(nav, nav_demonstrator, seed, budget=9, hidden=FAST["hidden"])
        assert batched[i].float().argmax(-1).tolist() == lit["chosen"], f"seed {seed}"
        torch.testing.assert_close(state.buffer.obs[i, :3], lit["demos"].obs[0, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(state.buffer.obs[i], lit["demos"].obs[0], atol=1e-2, rtol=0)
    log = state.turns["log"]
    assert len(log) == 6 and len(set(tuple(e["agent"]) for e in log)) > 1  # it chose


@pytest.mark.slow
def test_r2bc_under_a_turn_rule_resumes_from_its_checkpoint_as_if_never_stopped(nav, nav_demonstrator):
    """``r2bc train --turns uncertainty``: the method's own step follows the rule, and the rule's state (the
    ensemble, its refits, its choices) travels in the checkpoint, so a run killed at a point ends as one that
    was not."""
    ctx = Context(nav, nav_demonstrator, [0], budget=9, turns="uncertainty", **FAST)
    r2bc = schedule_of(ctx)  # what the run loop follows for R2BC (r2bc.experiment.run)
    _, whole = _teach(ctx, r2bc, 9)
    _, direct = _teach(ctx, NeedSchedule(ctx, "uncertainty"), 9)
    assert torch.equal(whole.buffer.obs, direct.buffer.obs)
    team, state = _teach(ctx, r2bc, 6)
    saved = {"state": state.to_dict(), "team": team.state_dict()}
    resumed_team = ctx.new_team("decentralized")
    resumed_team.load_state_dict(saved["team"])
    resumed = run_alone(nav, r2bc.steps(ctx, MethodState.from_dict(saved["state"]), resumed_team, 9))
    assert torch.equal(resumed.buffer.obs, whole.buffer.obs) and torch.equal(resumed.buffer.keep, whole.buffer.keep)
    assert resumed.turns["log"] == whole.turns["log"] and resumed.turns["ensemble_fits"] == 3


def test_an_unknown_rule_is_named():
    with pytest.raises(ValueError, match="unknown turn rule 'fairest'.*round-robin, uncertainty, weakest"):
        check_rule("fairest")


def test_the_studys_first_table_has_every_comparisons_verdict(tmp_path):
    """benchmarks/turns.py's summary (the README's table): a row per cell, each rule's verdict on both measures,
    the same verdicts and differences as its table of every comparison (the archived expert cells)."""
    import importlib.util
    import shutil
    from pathlib import Path

    import pandas as pd

    root = Path(__file__).resolve().parent.parent
    spec = importlib.util.spec_from_file_location("turns_study", root / "benchmarks" / "turns.py")
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    shutil.copytree(root / "results" / "archive" / "turns-before-flags" / "cells", tmp_path / "cells")
    text = study.summarize(tmp_path, study.cells(["tasks"], ["expert"], 24), 10, 1.0, "turns")
    glance = [line.split(" | ") for line in text.splitlines() if line.startswith("| ")][1:5]  # after its header
    every = pd.read_csv(tmp_path / "comparisons.csv")
    assert [row[0].lstrip("| ") for row in glance] == ["navigation", "balance", "buzz_wire", "transport"]
    for row in glance:
        for shown, rule, measure in zip(row[2:], ["uncertainty"] * 2 + ["weakest"] * 2, ["auc", "to_level"] * 2):
            (r,) = every[(every.task == row[0].lstrip("| ")) & (every.rule == rule) & (every.measure == measure)
                         ].itertuples()
            assert shown.rstrip(" |").startswith(r.verdict)
            if r.verdict != "neither reaches it":
                assert f"({r.difference:+.3f})" in shown or f"({r.difference:+.1f})" in shown


def test_a_comparison_says_helps_hurts_no_difference_or_inconclusive_as_its_tests_show():
    """r2bc.experiment.curves.compare, on per-seed curves made to be each case: a difference shown (paired t),
    parity shown (paired TOST within the margin), neither (inconclusive), and a level no seed reaches (no test,
    out of both Holm families)."""
    import math

    import numpy as np
    import pandas as pd

    from r2bc.experiment.curves import AUC_MARGIN, compare

    rng = np.random.default_rng(0)
    base = rng.uniform(0.4, 0.6, 10)
    arms = {"better": base + 0.2 + rng.normal(0, 0.01, 10), "same": base + rng.normal(0, 0.005, 10),
            "noisy": base + rng.normal(0, 0.3, 10)}
    rows = [{"cell": "c", "rule": rule, "seed": s, "auc": float(auc[s]), "to_level": math.inf, "final": 0.5}
            for rule, auc in {"round-robin": base, **arms}.items() for s in range(10)]
    table = compare(pd.DataFrame(rows), "rule", "round-robin", ["cell"], lambda g: (96, 16))
    verdict = {(r.rule, r.measure): r.verdict for r in table.itertuples()}
    assert verdict == {("better", "auc"): "helps", ("same", "auc"): "no difference", ("noisy", "auc"): "inconclusive",
                       **{(rule, "to_level"): "neither reaches it" for rule in arms}}
    auc = table[table.measure == "auc"]
    assert table[table.measure == "to_level"].p.isna().all() and auc.margin.eq(AUC_MARGIN).all()
    raw = auc.sort_values("p").p.to_numpy()  # Holm over the three tested rows only
    assert auc.sort_values("p").p_holm.to_numpy()[0] == pytest.approx(min(1.0, 3 * raw[0]))
