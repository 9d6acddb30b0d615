"""Any VMAS scenario as a task, from the command line alone: vmas:<scenario> with --agents, --horizon and
--scenario-arg; clear errors; the scenario's own action bounds; [B, 1] rewards; an expert trained and used."""

import subprocess
import sys

import pytest
import torch

from r2bc.cli import main
from r2bc.collect import collect, random_actor
from r2bc.tasks import get_task
from r2bc.tasks.vmas import vmas_task_name


def test_a_vmas_scenario_is_a_task_with_its_own_bounds_and_agent_count():
    give_way = get_task("vmas:give_way")  # a fixed team of 2, actions within +-0.5 (VMAS u_range)
    assert give_way.n_agents == 2 and give_way.action_high == (0.5, 0.5) and not give_way.passes_n_agents
    episodes = collect(give_way, torch.arange(4).view(1, 4), random_actor(give_way, torch.Generator().manual_seed(0)))
    assert episodes.action.abs().max() <= 0.5 and torch.isfinite(episodes.returns).all()
    dispersion = get_task(vmas_task_name("dispersion", agents=4, horizon=50, kwargs={"share_reward": True}))
    assert dispersion.n_agents == 4 and dispersion.horizon == 50 and dispersion.kwargs == {"share_reward": True}
    assert get_task(dispersion.name) is dispersion  # the name is all a run folder stores


def test_rewards_given_as_b_by_1_are_counted():
    wheel = get_task("vmas:wheel[agents=3]")  # VMAS's wheel returns each agent's reward as [B, 1]
    episodes = collect(wheel, torch.arange(3).view(1, 3), random_actor(wheel, torch.Generator().manual_seed(0)))
    assert episodes.reward.shape == (1, 3, wheel.horizon) and torch.isfinite(episodes.returns).all()


@pytest.mark.parametrize("args, message", [
    (["--task", "vmas:giveway"], "VMAS has no scenario 'giveway' (did you mean give_way"),
    (["--task", "vmas:dispersion", "--scenario-arg", "colour=red"], "takes no argument colour"),
    (["--task", "vmas:give_way", "--agents", "3"], "makes 2 agents, not 3; it takes no n_agents"),
    (["--task", "navigation", "--scenario-arg", "lidar_range=1"], "are for vmas:<scenario> tasks"),
    (["--task", "buzz_wire", "--agents", "3"], "buzz_wire has a fixed team of 2 agents"),
    (["--task", "navigation", "--agents", "6"], "no expert for navigation[agents=6] at experts/navigation_agents=6.pt"),
    (["--task", "vmas:dispersion", "--agents", "5"], "no expert for vmas:dispersion[agents=5] at experts/"),
    (["--task", "vmas:dispersion", "--agents", "4"], "no expert for vmas:dispersion at experts/"),  # its default
    (["--task", "vmas:dispersion", "--horizon", "0"], "--horizon must be >= 1 (steps per episode), got 0"),
    (["--task", "navigation", "--horizon", "0"], "--horizon must be >= 1 (steps per episode), got 0"),
])
def test_bad_scenarios_arguments_and_missing_experts_are_one_line_errors(args, message, capsys, tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["train", *args, "--budget", "6", "--eval-every", "6", "--seeds", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_a_scenario_no_named_task_uses_trains_an_expert_then_r2bc_and_jbc(tmp_path):
    """The command line alone: a MAPPO expert for VMAS's dispersion, then R2BC and JBC from it."""
    run = lambda *a: subprocess.run([sys.executable, "-m", "r2bc.cli", *a], cwd=tmp_path, capture_output=True,
                                    text=True, timeout=600)
    task = ["--task", "vmas:dispersion", "--agents", "2", "--horizon", "40"]
    trained = run("expert", "train", *task, "--frames", "8000", "--frames-per-iter", "4000")
    assert trained.returncode == 0, trained.stderr[-2000:]
    assert (tmp_path / "experts" / "vmas_dispersion_agents=2_horizon=40.pt").exists()
    train = ["train", *task, "--method", "r2bc", "jbc", "--budget", "4", "--seeds", "1", "--eval-every", "4",
             "--hidden", "16", "16"]
    done = run(*train)
    if "WEAK EXPERT" in trained.stdout:  # 8000 frames may give one no better than random: refused, in one line
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr[-2000:]
        assert "no better than random" in done.stderr and "--accept-weak-expert" in done.stderr
        assert "1 = expert" not in done.stdout  # no flipped scale printed
        done = run(*train, "--accept-weak-expert")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "vmas:dispersion[agents=2,horizon=40]: normalized score" in done.stdout
    assert (tmp_path / "runs" / "vmas_dispersion_agents=2_horizon=40-r2bc+jbc-b4-s1" / "results.csv").exists()


def test_a_named_task_with_another_team_size_keeps_its_settings():
    six = get_task("navigation[agents=6]")
    nav = get_task("navigation")
    assert six.n_agents == 6 and six.kwargs == nav.kwargs and six.success is nav.success and six.has_heuristic
    assert get_task("navigation[agents=3]") is nav  # the named task itself
    episodes = collect(six, torch.arange(2).view(1, 2), random_actor(six, torch.Generator().manual_seed(0)))
    assert episodes.obs.shape[3] == 6


def test_a_default_spelled_out_names_the_same_task():
    from r2bc.tasks import resolve_task

    assert resolve_task("vmas:dispersion", horizon=100) == resolve_task("vmas:dispersion") == "vmas:dispersion"
    assert resolve_task("vmas:dispersion", agents=get_task("vmas:dispersion").n_agents) == "vmas:dispersion"
    assert resolve_task("vmas:dispersion", agents=5) == "vmas:dispersion[agents=5]"
    assert resolve_task("navigation", agents=3, horizon=100) == "navigation"
    assert resolve_task("navigation", horizon=50) == resolve_task("navigation", agents=3, horizon=50) != "navigation"


def test_budget_per_agent_is_the_budget_for_every_agent(tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.chdir(tmp_path)
    args = ["train", "--method", "r2bc", "--seeds", "1", "--eval-every", "6", "--hidden", "8", "--quiet"]
    assert main([*args, "--budget-per-agent", "2", "--out", "per-agent"]) == 0
    config = json.loads((tmp_path / "per-agent" / "config.json").read_text())
    assert config["config"]["budget"] == 6  # navigation's 3 agents x 2
    assert main([*args, "--budget", "6", "--budget-per-agent", "2", "--out", "both"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main([*args, "--budget-per-agent", "0", "--out", "none"]) == 2
    assert "--budget-per-agent must be >= 1" in capsys.readouterr().err


def test_a_scenario_that_cannot_succeed_says_n_a_rather_than_zero():
    assert get_task("vmas:flocking").has_success is False  # flocking has no done(): success would read 0%
    assert get_task("vmas:dispersion").has_success and get_task("navigation").has_success
