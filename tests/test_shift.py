"""Covariate shift (r2bc.shift): zero is not what a finite sample gives, so a shift must clear its noise floor."""

import re

import numpy as np
import pandas as pd
import pytest
import torch

from r2bc.shift import covariate_shift, energy_distance


def test_the_same_distribution_stays_at_its_floor_and_a_moved_one_clears_it():
    g = torch.Generator().manual_seed(0)
    taught = torch.randn(3000, 6, generator=g)
    same = torch.randn(3000, 6, generator=g)
    moved = torch.randn(3000, 6, generator=g) + torch.tensor([0.3, 0, 0, 0, 0, 0])  # 0.3 sd along one feature
    still = covariate_shift(taught, same)
    shifted = covariate_shift(taught, moved)
    assert not still.above_floor and shifted.above_floor
    assert shifted.distance > 5 * still.floor
    assert covariate_shift(taught, moved) == shifted  # seeded: the same sets give the same numbers


def test_energy_distance_is_zero_for_one_set_and_grows_with_the_gap():
    x = torch.randn(500, 3, generator=torch.Generator().manual_seed(1))
    assert energy_distance(x, x) == pytest.approx(0.0, abs=1e-12)
    gaps = [energy_distance(x, x + d) for d in (0.5, 1.0, 2.0)]
    assert gaps == sorted(gaps) and gaps[0] > 0


def test_bad_sets_are_one_clear_error():
    with pytest.raises(ValueError, match="same features"):
        energy_distance(torch.zeros(5, 3), torch.zeros(5, 4))
    with pytest.raises(ValueError, match="at least 4 taught"):
        covariate_shift(torch.zeros(3, 2), torch.zeros(10, 2))


def test_every_evaluation_point_records_the_shift_of_the_states_its_score_came_from(tiny_run):
    """The final budget's recorded shift is measured again from the method's final policies and buffers: the
    same evaluation episodes, the same states, the same number; and the report's section reads it."""
    from r2bc.evaluate import evaluate
    from r2bc.experiment.covariate import has_shift, shift_lines
    from r2bc.methods import MethodState
    from r2bc.policies import load_policy
    from r2bc.shift import agent_shifts
    from r2bc.storage.files import load_torch
    from r2bc.tasks import get_task

    run = tiny_run / "navigation"
    results = pd.read_csv(run / "results.csv")
    assert has_shift(results) and results["shift"].notna().all() and (results.shift_agents == 3).all()
    for method in ("r2bc", "jbc", "offline_noop"):
        team, _ = load_policy(run / method / "policy.pt")
        state = MethodState.from_dict(load_torch(run / method / "state.pt"))
        episodes = evaluate(get_task("navigation"), team.act, len(team.seeds))
        shifts = agent_shifts(state.buffer.obs, state.buffer.keep, episodes.obs, episodes.alive)
        recorded = results[results.method == method].set_index("seed")
        for i, seed in enumerate(team.seeds):
            assert episodes.returns[i].mean().item() == pytest.approx(recorded.loc[seed, "return"], rel=1e-6)
            assert np.mean([x.distance for x in shifts[i]]) == pytest.approx(recorded.loc[seed, "shift"], rel=1e-9)
            assert sum(x.above_floor for x in shifts[i]) == recorded.loc[seed, "shift_above_floor"]
    text = "\n".join(shift_lines(results.assign(task="navigation")))
    assert "| navigation | r2bc |" in text and re.search(r"agrees with the loss gap .* on [01] of 1 tasks", text)


def test_a_table_without_the_shift_says_how_to_get_it(tmp_path):
    from r2bc.experiment.covariate import shift_section

    old = pd.DataFrame({"task": ["navigation"], "method": ["r2bc"], "seed": [0], "eval_point": [6], "demos": [6],
                        "loss_gap": [0.1], "normalized_score": [0.5]})
    assert "rerun the sweep" in "\n".join(shift_section(old, tmp_path))
    assert not (tmp_path / "shift.png").exists()
