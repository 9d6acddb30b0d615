import dataclasses
import json
import shutil

import pandas as pd
import pytest
import torch

import r2bc
import r2bc.experiment.run as run_module
from r2bc.cli import main
from r2bc.experiment.run import RunConfig, run_experiment
from r2bc.fit import FitSettings
from r2bc.methods import METHODS, get_method

SMALL = dict(task="navigation", methods=("r2bc", "jbc"), budget=6, seeds=2, eval_every=6, hidden=(16, 16),
             fit=FitSettings(max_steps=60))
#: every method, two evaluation points each (every method's advance is called at least twice)
EVERY = dict(SMALL, methods=tuple(METHODS), eval_every=3)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs") / "a"
    return folder, run_experiment(RunConfig(**SMALL), folder, progress=False)


@pytest.fixture(scope="module")
def every_method_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs") / "every"
    return folder, run_experiment(RunConfig(**EVERY), folder, progress=False)


def _rows(results, name):
    return results[results.method == name].reset_index(drop=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(METHODS))
def test_same_seed_same_results_for_every_method(every_method_run, tmp_path, name):
    alone = run_experiment(RunConfig(**{**EVERY, "methods": (name,)}), tmp_path / name, progress=False)
    pd.testing.assert_frame_equal(_rows(every_method_run[1], name), alone)
    assert sorted(set(alone.eval_point)) == [3, 6] and (alone.demos <= 6).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_resumes_after_a_kill_to_identical_results(every_method_run, tmp_path, monkeypatch, name):
    config = RunConfig(**{**EVERY, "methods": (name,)})
    calls = {"n": 0}
    method = get_method(name)

    def steps(*args):
        calls["n"] += 1
        if calls["n"] == 2:  # after the first evaluation point was checkpointed
            raise KeyboardInterrupt
        return (yield from method.steps(*args))

    monkeypatch.setattr(run_module, "get_method", lambda n: dataclasses.replace(method, steps=steps))
    with pytest.raises(KeyboardInterrupt):
        run_experiment(config, tmp_path / "killed", progress=False)
    assert torch.load(tmp_path / "killed" / name / "state.pt", weights_only=True)["rows"]
    monkeypatch.undo()
    resumed = run_experiment(config, tmp_path / "killed", progress=False)
    pd.testing.assert_frame_equal(_rows(every_method_run[1], name), resumed)


@pytest.mark.slow
def test_same_seed_same_results(small_run, tmp_path):
    folder, a = small_run
    b = run_experiment(RunConfig(**SMALL), tmp_path / "b", progress=False)
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == ["task", "method", "seed", "eval_point", "demos", "labelled_steps", "return",
                               "normalized_score", "success", "final_distance", "train_loss", "test_loss", "loss_gap",
                               "shift", "shift_floor", "shift_above_floor", "shift_agents", "taught_per_agent",
                               "heldout_return", "heldout_score"]
    assert (a.test_loss > 0).all() and (a.train_loss > 0).all()
    # every agent has demonstrations (R2BC's 6 episodes, 2 per agent; JBC's 6 joint ones), so each one's shift is measured
    assert (a.shift_agents == 3).all() and (a["shift"] > 0).all() and (a.shift_floor > 0).all()
    assert set(a[a.method == "r2bc"].taught_per_agent) == {"2 2 2"} and set(a[a.method == "jbc"].taught_per_agent) == {"6 6 6"}
    assert sorted(set(a.demos)) == [6] and len(a) == 2 * 2
    # an R2BC episode labels one agent, a JBC episode all three
    r2bc_steps = a[(a.method == "r2bc") & (a.demos == 6)].labelled_steps
    jbc_steps = a[(a.method == "jbc") & (a.demos == 6)].labelled_steps
    assert (jbc_steps.values % 3 == 0).all() and (r2bc_steps.values <= 6 * 100).all()
    for name in ("config.json", "reference.json", "results.csv", "r2bc/policy.pt", "r2bc/buffers.pt"):
        assert (folder / name).exists()
    buffers = torch.load(folder / "r2bc" / "buffers.pt", weights_only=True)
    assert set(buffers["buffers"]) == {f"seed{s}/agent{n}" for s in (0, 1) for n in range(3)}
    assert buffers["r2bc_version"] == r2bc.__version__ and buffers["obs_dim"] == 18 and buffers["n_agents"] == 3


def test_the_final_policies_are_scored_on_200_held_out_episodes_too(small_run):
    folder, results = small_run
    episodes = pd.read_parquet(folder / "final_episodes.parquet")
    counts = episodes.groupby(["method", "episodes"]).size().to_dict()
    assert counts == {(m, "heldout"): 2 * 200 for m in ("r2bc", "jbc")} | {(m, "paper"): 2 * 50 for m in ("r2bc", "jbc")}
    for row in results.itertuples():  # one point (the budget): every row is a final one
        mine = episodes[(episodes.method == row.method) & (episodes.seed == row.seed)]
        assert mine[mine.episodes == "paper"].normalized_score.mean() == pytest.approx(row.normalized_score, abs=1e-5)
        assert mine[mine.episodes == "heldout"].normalized_score.mean() == pytest.approx(row.heldout_score, abs=1e-5)
        assert mine[mine.episodes == "heldout"]["return"].mean() == pytest.approx(row.heldout_return, abs=1e-5)
    paper, held = (json.loads((folder / f).read_text()) for f in ("reference.json", "heldout_reference.json"))
    assert paper["expert_return"] != held["expert_return"]  # other episodes, their own 0 and 1
    assert held["expert_return"] > held["random_return"]


def test_saved_policy_says_what_it_is_and_loads_to_the_same_policy(small_run):
    from r2bc.policies import load_policy

    folder = small_run[0]
    team, info = load_policy(folder / "r2bc" / "policy.pt")
    assert (info["task"], info["method"], info["n_agents"], info["obs_dim"], info["action_dim"]) == \
        ("navigation", "r2bc", 3, 18, 2)
    assert info["r2bc_version"] == r2bc.__version__ and info["kind"] == "decentralized"
    state = torch.load(folder / "r2bc" / "state.pt", weights_only=True)
    again = type(team)(team.kind, team.seeds, team.shape, (16, 16))
    again.load_state_dict(state["team"])
    obs = torch.randn(2, 4, 3, 18)
    torch.testing.assert_close(team.act(obs), again.act(obs), rtol=0, atol=0)
    with pytest.raises(ValueError, match="not an r2bc policy file"):
        load_policy(folder / "r2bc" / "buffers.pt")


@pytest.mark.slow
def test_budgets_that_are_not_whole_rounds(tmp_path):
    """R2BC moves in rounds of 3 on navigation: at points 4, 8, 10 it is evaluated after 3, 6 and 9
    demonstrations, and says so; the joint methods stop exactly at each point; nobody runs past the budget."""
    config = RunConfig(**{**SMALL, "methods": ("r2bc", "jbc", "dagger"), "budget": 10, "eval_every": 4, "seeds": 1})
    results = run_experiment(config, tmp_path / "b10", progress=False)
    for name, demos in [("r2bc", [3, 6, 9]), ("jbc", [4, 8, 10]), ("dagger", [4, 8, 10])]:
        rows = _rows(results, name)
        assert rows.eval_point.tolist() == [4, 8, 10] and rows.demos.tolist() == demos, (name, rows)
    from r2bc.experiment.table import format_table

    table = format_table(results)
    assert "r2bc gives whole rounds (one demonstration per agent): evaluated at 3 for 4, 6 for 8, 9 for 10" in table
    with pytest.raises(ValueError, match="eval_every 2 is shorter than one round of r2bc"):
        RunConfig(**{**SMALL, "eval_every": 2})


def test_two_points_in_one_round_are_both_reported(tmp_path):
    config = RunConfig(**{**SMALL, "methods": ("r2bc",), "budget": 7, "eval_every": 6, "seeds": 1})
    rows = run_experiment(config, tmp_path / "b7", progress=False)
    assert rows.eval_point.tolist() == [6, 7] and rows.demos.tolist() == [6, 6]
    assert rows["return"].nunique() == 1  # one evaluation, two rows


def test_the_default_table_shows_each_seed_and_says_what_it_shows(small_run, capsys):
    from r2bc.experiment.table import conclusion, format_table

    folder, results = small_run
    table = format_table(results)
    assert "each seed's score in brackets" in table and "[" in table and "±" not in table
    line = conclusion(results, folder)
    assert line.startswith("At 6 demonstrations the learned teams reach r2bc ") and str(folder) in line
    assert "\n" not in line


def test_a_folder_made_by_another_version_is_refused(small_run, tmp_path):
    folder = tmp_path / "old"
    shutil.copytree(small_run[0], folder)
    config = json.loads((folder / "config.json").read_text())
    config["r2bc_version"] = "0.1.9"
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=f"made by r2bc 0.1.9, this is r2bc {r2bc.__version__}"):
        run_experiment(RunConfig(**SMALL), folder, progress=False)


def test_bad_input_gets_one_line_errors(tmp_path, capsys):
    cases = [
        (["train", "--task", "navigaton"], "unknown task 'navigaton'"),
        (["train", "--method", "r2bcc"], "unknown method 'r2bcc'"),
        (["train", "--budget", "2"], "budget 2 is smaller than one round (3 demonstrations"),
        (["train", "--hidden", "0"], "hidden sizes must be whole numbers >= 1, got [0]"),
        (["train", "--eval-every", "1"], "eval_every 1 is shorter than one round of r2bc"),
        (["train", "--method", "dagger", "--stick-noise", "0.1"],
         "dagger needs a demonstrator that can label any state (can_relabel); simulated person (expert) cannot"),
        (["train", "--demonstrator", "robot"], "unknown demonstrator 'robot'"),
        (["train", "--expert", "missing.pt"], "no expert for navigation at missing.pt"),
        (["train", "--stick-noise", "nan"], "stick_noise must be a finite number >= 0, got nan"),
        (["train", "--device", "tpu"], "unknown device 'tpu': give cpu, cuda or cuda:<index>"),
    ]
    if not torch.cuda.is_available():
        cases.append((["train", "--device", "cuda"], "sees no CUDA GPU"))
    for argv, message in cases:
        assert main(argv + ["--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
    from r2bc.experts import expert_path
    from r2bc.tasks import get_task

    transport = str(expert_path(get_task("transport")))
    assert main(["expert", "eval", "--task", "navigation", "--checkpoint", transport]) == 2
    err = capsys.readouterr().err.strip()
    assert "takes observations of size 11, but task 'navigation' has 18" in err and len(err.splitlines()) == 1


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


def test_each_method_notes_its_progress_in_its_own_folder(small_run):
    folder, _ = small_run
    assert run_module.progress_of(folder) == {"r2bc": 6, "jbc": 6}


def test_two_processes_writing_one_file_at_once_both_succeed_and_leave_it_whole(tmp_path):
    """The Ray engine's units of a task (one process per method) wrote the task's progress file at once: the
    second rename found no temporary file (FileNotFoundError, the unit retried or lost). Two writers from
    outside, 300 writes each to one file and each to its own method's progress, as fast as they can."""
    import subprocess
    import sys

    script = ("import sys; from pathlib import Path; from r2bc.storage.files import write_json; "
              "import r2bc.experiment.run as run\n"
              "folder, me = Path(sys.argv[1]), sys.argv[2]\n"
              "for i in range(300):\n"
              "    write_json(folder / 'shared.json', {'writer': me, 'i': i, 'pad': 'x' * 4000})\n"
              "    run._note_progress(folder / me, i)\n")
    writers = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path), name], stderr=subprocess.PIPE)
               for name in ("dagger", "dart")]
    errors = [w.communicate(timeout=120)[1].decode() for w in writers]
    assert [w.returncode for w in writers] == [0, 0], errors
    last = json.loads((tmp_path / "shared.json").read_text())
    assert last["writer"] in ("dagger", "dart") and last["i"] == 299 and len(last["pad"]) == 4000
    assert run_module.progress_of(tmp_path) == {"dagger": 299, "dart": 299}
    assert not list(tmp_path.rglob("*.tmp"))
