import pytest

from r2bc.demonstrators import ExpertDemonstrator
from r2bc.experts import load_expert
from r2bc.processes import set_threads
from r2bc.tasks import get_task, make_env, reset_episodes

set_threads()


@pytest.fixture(scope="session")
def nav():
    return get_task("navigation")


@pytest.fixture(scope="session")
def nav_expert(nav):
    return load_expert(nav)


@pytest.fixture(scope="session")
def nav_demonstrator(nav_expert):
    return ExpertDemonstrator(nav_expert)


def obs_dim(task):
    return reset_episodes(make_env(task, 1), [0])[0].shape[-1]
