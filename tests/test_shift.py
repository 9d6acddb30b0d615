"""Covariate shift (r2bc.shift): zero is not what a finite sample gives, so a shift must clear its noise floor."""

import re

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


def test_a_sweep_folders_shift_is_measured_on_the_states_its_score_came_from(tiny_run):
    from r2bc.experiment.covariate import measure, shift_lines

    table = measure(tiny_run, progress=lambda line: None)
    assert table.return_matches.all()  # the rerun evaluation gives the return the run recorded
    assert sorted(table.method.unique()) == ["jbc", "offline_noop", "r2bc"] and set(table.agent) == {0, 1, 2}
    assert (table["shift"] > 0).all() and (table.floor > 0).all()
    text = "\n".join(shift_lines(table))
    assert "| navigation | r2bc |" in text and re.search(r"agrees with the loss gap .* on [01] of 1 tasks", text)
