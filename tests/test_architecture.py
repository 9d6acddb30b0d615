"""The package's shape: layers with arrows one way (README, Architecture).

    ground floor   randomness, timing, scaling, processes, storage.files     (need nothing of r2bc's)
    tasks          r2bc.tasks (the task table, VMAS probing, envs, the robot tasks)
    core           demonstrators, rollout, collect, buffer, policies, fit, evaluate, experts, methods,
                   takeovers, storage, session, web (the page and its server), options
    applications   experiment/, studio/, robot/ — each imports the core, never another application
    cli.py         the command line; nothing imports it

Every import counts, also one inside a function (benchmarks/import_graph.py reads them all).
"""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import import_graph  # noqa: E402

GROUND = {"r2bc.randomness", "r2bc.timing", "r2bc.scaling", "r2bc.processes", "r2bc.storage.files"}
APPLICATIONS = ("r2bc.experiment", "r2bc.studio", "r2bc.robot")
MAX_LINES = 400


def layer(module: str) -> int:
    if module in GROUND or module in ("r2bc", "r2bc.storage"):
        return 0
    if module.startswith("r2bc.tasks"):
        return 1
    if module.startswith(APPLICATIONS):
        return 3
    if module == "r2bc.cli":
        return 4
    return 2


def application(module: str):
    return next((a for a in APPLICATIONS if module == a or module.startswith(a + ".")), None)


@pytest.fixture(scope="module")
def graph():
    return import_graph.graph()


def test_no_import_cycles(graph):
    edges, _, _ = graph
    cycles = [c for c in import_graph.strongly_connected(edges) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_arrows_run_down_the_layers_and_applications_stay_apart(graph):
    edges, _, _ = graph
    upward = [(a, b) for a, ws in edges.items() for b in ws if layer(b) > layer(a)]
    assert not upward, f"imports of a higher layer: {upward}"
    across = [(a, b) for a, ws in edges.items() for b in ws
              if application(a) and application(b) and application(a) != application(b)]
    assert not across, f"an application imports another one: {across}"


def test_nothing_imports_the_command_line(graph):
    edges, _, _ = graph
    assert [a for a, ws in edges.items() if "r2bc.cli" in ws] == []


def test_no_source_file_is_over_400_lines(graph):
    _, _, lines = graph
    assert {m: n for m, n in lines.items() if n > MAX_LINES} == {}


def test_the_ground_floor_needs_nothing_of_r2bc(graph):
    edges, _, _ = graph
    for module in GROUND:
        assert edges[module] <= {"r2bc"}, (module, edges[module])
