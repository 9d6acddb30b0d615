import dataclasses
import json
import shutil

import pandas as pd
import pytest
import torch

import r2bc.run as run_module
from r2bc.cli import main
from r2bc.fit import FitSettings
from r2bc.methods import get_method
from r2bc.run import RunConfig, run_experiment

SMALL = dict(task="navigation", methods=("r2bc", "jbc"), budget=6, seeds=2, eval_every=6, hidden=(16, 16),
             fit=FitSettings(max_steps=60))


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs") / "a"
    return folder, run_experiment(RunConfig(**SMALL), folder, progress=False)


def test_same_seed_same_results(small_run, tmp_path):
    folder, a = small_run
    b = run_experiment(RunConfig(**SMALL), tmp_path / "b", progress=False)
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == ["task", "method", "seed", "eval_point", "demos", "labelled_steps", "return",
                               "normalized_score", "success", "train_loss", "test_loss", "loss_gap"]
    assert (a.test_loss > 0).all() and (a.train_loss > 0).all()
    assert sorted(set(a.demos)) == [6] and len(a) == 2 * 2
    # an R2BC episode labels one agent, a JBC episode all three
    r2bc = a[(a.method == "r2bc") & (a.demos == 6)].labelled_steps
    jbc = a[(a.method == "jbc") & (a.demos == 6)].labelled_steps
    assert (jbc.values % 3 == 0).all() and (r2bc.values <= 6 * 100).all()
    for name in ("config.json", "reference.json", "results.csv", "r2bc/policy.pt", "r2bc/buffers.pt"):
        assert (folder / name).exists()
    buffers = torch.load(folder / "r2bc" / "buffers.pt", weights_only=True)["buffers"]
    assert set(buffers) == {f"seed{s}/agent{n}" for s in (0, 1) for n in range(3)}


def test_killed_run_resumes_to_identical_results(small_run, tmp_path, monkeypatch):
    full = small_run[1]

    calls = {"n": 0}

    def dying(name):
        method = get_method(name)

        def advance(*args):
            calls["n"] += 1
            if calls["n"] == 2:  # after R2BC's first round
                raise KeyboardInterrupt
            return method.advance(*args)

        return dataclasses.replace(method, advance=advance)

    monkeypatch.setattr(run_module, "get_method", dying)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(RunConfig(**SMALL), tmp_path / "killed", progress=False)
    assert (tmp_path / "killed" / "r2bc" / "state.pt").exists()
    monkeypatch.undo()
    resumed = run_experiment(RunConfig(**SMALL), tmp_path / "killed", progress=False)
    pd.testing.assert_frame_equal(full, resumed)


def test_bad_input_gets_one_line_errors(tmp_path, capsys):
    cases = [
        (["train", "--task", "navigaton"], "unknown task 'navigaton'"),
        (["train", "--method", "r2bcc"], "unknown method 'r2bcc'"),
        (["train", "--budget", "2"], "budget 2 is smaller than one round (3 demonstrations"),
    ]
    for argv, message in cases:
        assert main(argv + ["--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err


def test_run_folder_checks(small_run, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(small_run[0], folder)
    before = (folder / "results.csv").read_text()
    with pytest.raises(ValueError, match="other settings.*budget: folder has 6, command line asks 9"):
        run_experiment(RunConfig(**{**SMALL, "budget": 9}), folder, progress=False)
    assert main(["train", "--budget", "9", "--out", str(folder)]) == 2
    assert "was made with other settings" in capsys.readouterr().err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an r2bc run folder"):
        run_experiment(RunConfig(**SMALL), foreign, progress=False)
    (folder / "r2bc" / "state.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="state.pt is corrupt"):
        run_experiment(RunConfig(**SMALL), folder, progress=False)
    assert (folder / "results.csv").read_text() == before  # nothing recorded was lost
    bad_config = tmp_path / "bad"
    bad_config.mkdir()
    (bad_config / "config.json").write_text(json.dumps({"schema": "something-else"}))
    with pytest.raises(ValueError, match="not an r2bc run folder of schema"):
        run_experiment(RunConfig(**SMALL), bad_config, progress=False)
