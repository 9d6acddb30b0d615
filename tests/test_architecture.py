"""The package's shape: layers with arrows one way (docs/architecture.md), checked by import-linter's
contract in pyproject.toml (``lint-imports``); cycles and file lengths here.

    ground floor   randomness, timing, scaling, processes, storage.files     (need nothing of r2bc's)
    tasks          r2bc.tasks (the task table, VMAS probing, envs, the robot tasks)
    core           demonstrators, rollout, collect, buffer, policies, fit, evaluate, experts, methods,
                   takeovers, storage, session, web (the page and its server), options
    applications   experiment/, studio/, robot/ — each imports the core, never another application
    cli.py         the command line; nothing imports it

Every import counts, also one inside a function (r2bc.testing.import_graph reads them all).
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
from r2bc.testing import import_graph

GROUND = {"r2bc.randomness", "r2bc.timing", "r2bc.scaling", "r2bc.processes", "r2bc.storage.files"}
MAX_LINES = 400


@pytest.fixture(scope="module")
def graph():
    return import_graph.graph()


def test_no_import_cycles(graph):
    edges, _, _ = graph
    cycles = [c for c in import_graph.strongly_connected(edges) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_arrows_run_down_the_layers_and_applications_stay_apart():
    """import-linter's layers contract: nothing imports the command line, no application another, no module
    one of a higher layer (every import counts, also one inside a function)."""
    import subprocess

    from r2bc.testing.extras import tool

    lint = tool("lint-imports", "test")
    done = subprocess.run([lint, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:]
    assert "1 kept, 0 broken" in done.stdout


def test_no_source_file_is_over_400_lines(graph):
    _, _, lines = graph
    assert {m: n for m, n in lines.items() if n > MAX_LINES} == {}


def test_the_ground_floor_needs_nothing_of_r2bc(graph):
    edges, _, _ = graph
    for module in GROUND:
        assert edges[module] <= {"r2bc"}, (module, edges[module])
