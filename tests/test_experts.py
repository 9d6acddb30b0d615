import pytest
import torch

from r2bc.evaluate import evaluate, random_return
from r2bc.experiment.run import RunConfig, run_experiment
from r2bc.experts import Expert, expert_card, expert_path, load_expert
from r2bc.tasks import TASKS, get_task

SHIPPED = [n for n in TASKS if expert_path(get_task(n)).exists()]

from conftest import obs_dim


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_expert_beats_random_by_a_clear_margin(name):
    task = get_task(name)
    expert = load_expert(task, obs_dim=obs_dim(task))
    expert_ret = evaluate(task, expert).returns.mean().item()
    rand_ret, _ = random_return(task)
    card = expert_card(task)
    assert expert_ret == pytest.approx(card["eval_return"], abs=1e-3)  # the card tells the truth
    margin = 0.5 * max(abs(rand_ret), 1.0) if name != "transport" else 3.0
    assert expert_ret > rand_ret + margin, (expert_ret, rand_ret)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if t.has_heuristic])
def test_shipped_expert_beats_vmas_heuristic(name):
    from r2bc.tasks.heuristics import heuristic_actor

    task = get_task(name)
    expert_ret = evaluate(task, load_expert(task)).returns.mean().item()
    heuristic_ret = evaluate(task, heuristic_actor(task)).returns.mean().item()
    assert expert_ret > heuristic_ret, (expert_ret, heuristic_ret)


def test_expert_of_the_wrong_size_is_refused(tmp_path, nav):
    path = tmp_path / "other.pt"
    Expert(16, 2, [8]).save(path, get_task("balance"))
    with pytest.raises(ValueError, match="observations of size 16, but task 'navigation' has 18"):
        load_expert(nav, path, obs_dim=18)
    with pytest.raises(ValueError, match="observations of size 16"):
        run_experiment(RunConfig(budget=3, seeds=1, expert=str(path)), tmp_path / "run", progress=False)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable r2bc expert"):
        load_expert(nav, tmp_path / "junk.pt")


@pytest.mark.parametrize("name", ["navigation", "robot_navigation"])
def test_exported_actor_acts_like_benchmarl_policy(name, tmp_path):
    """The plain-torch expert gives BenchMARL's deterministic MAPPO action exactly, also where the actions are
    bounded otherwise than [-1, 1] (the robots' velocities)."""
    pytest.importorskip("benchmarl")
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r2bc.experts.mappo import build_experiment, export_actor
    from r2bc.experts.settings import MappoSettings

    task = get_task(name)
    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(task, settings, tmp_path, callbacks=[])
    policy = experiment.group_policies["agents"]
    with torch.no_grad():
        for p in policy.parameters():
            p.mul_(3.0)  # push the Gaussian's mean into tanh's curved part
    O = obs_dim(task)
    obs = torch.randn(7, 3, O)
    td = TensorDict({"agents": TensorDict({"observation": obs}, batch_size=[7, 3])}, batch_size=[7])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = policy(td)["agents", "action"]
    torch.testing.assert_close(export_actor(experiment, task, settings.hidden)(obs), expected)


def test_expert_loaded_into_benchmarl_actor_exports_back_unchanged(nav, tmp_path):
    """--init-from and --init-from-heuristic start MAPPO's actor from an r2bc expert: the round trip is exact."""
    pytest.importorskip("benchmarl")
    from r2bc.experts.mappo import _load_actor, build_experiment, export_actor
    from r2bc.experts.settings import MappoSettings

    settings = MappoSettings(frames=6000, hidden=(32, 32))
    experiment = build_experiment(nav, settings, tmp_path, callbacks=[])
    start = Expert(18, 2, [32, 32])
    _load_actor(experiment, start, init_std=0.2)
    obs = torch.randn(5, 3, 18)
    torch.testing.assert_close(export_actor(experiment, nav, settings.hidden)(obs), start(obs))
