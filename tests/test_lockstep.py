"""Batch invariance: a training seed's rows do not depend on which seeds and methods share its batches. Every
method alone with seed 0 gives bitwise the rows of seed 0 in the lockstep run of all methods and two seeds (the
local engine, r2bc.engine) — on navigation, on transport (contacts: VMAS's soft contact forces) and on buzz wire
(joints: VMAS recomputes them over the whole batch whenever an entity is placed)."""

import pandas as pd
import pytest

from r2bc.engine import batch_invariant
from r2bc.experiment.run import RunConfig, run_experiment, run_one_method
from r2bc.fit import FitSettings
from r2bc.methods import METHODS

COLUMNS = ["demos", "labelled_steps", "return", "success", "final_distance", "train_loss", "test_loss",
           "heldout_return"]


def test_this_process_uses_the_batch_invariant_kernels():
    assert batch_invariant(), "torch was imported before r2bc (tests/conftest.py imports r2bc first)"


@pytest.mark.slow
@pytest.mark.parametrize("task,budget,methods", [
    ("navigation", 6, tuple(METHODS)),
    # contacts: a method of each schedule (round-robin, joint once, DAgger's and DART's rounds; DART's rows were
    # the ones that moved with the batch here), one network per agent and a joint one
    ("transport", 8, ("r2bc", "jbc", "dec_dagger", "dart", "central_r2bc")),
    ("buzz_wire", 4, ("dagger",))])  # long episodes: the method whose rows moved with the batch
def test_every_method_alone_equals_its_seed_in_the_lockstep_run(task, budget, methods, tmp_path):
    small = dict(task=task, budget=budget, eval_every=budget // 2, hidden=(16, 16), fit=FitSettings(max_steps=100))
    lockstep = run_experiment(RunConfig(methods=methods, seeds=2, **small), tmp_path / "all", progress=False)
    assert set(lockstep.method) == set(methods)
    for method in methods:
        alone = pd.DataFrame(run_one_method(RunConfig(methods=(method,), seeds=1, **small), tmp_path / method,
                                            method))
        beside = lockstep[(lockstep.method == method) & (lockstep.seed == 0)].reset_index(drop=True)
        pd.testing.assert_frame_equal(alone[COLUMNS], beside[COLUMNS], check_exact=True, obj=method)
        assert len(alone) == 2
