"""Demonstrations that travel (r2bc.datasets): a run's buffers out as Minari datasets, one per agent, and back."""

import subprocess
import sys

import numpy as np
import pytest
from r2bc.testing.extras import needs

from r2bc.methods import MethodState
from r2bc.storage.files import load_torch


@pytest.fixture(scope="module")
def run_folder(tiny_run):
    return tiny_run / "navigation"


def test_a_runs_buffer_comes_back_from_minari_bitwise(run_folder, tmp_path):
    needs("minari")
    done = subprocess.run([sys.executable, "-m", "r2bc.cli", "dataset", "export", str(run_folder), "--format",
                           "minari", "--seed", "1", "--out", str(tmp_path / "datasets")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "3 datasets in" in done.stdout
    from r2bc.datasets import load_minari, r2bc_metadata

    buffer = MethodState.from_dict(load_torch(run_folder / "r2bc" / "state.pt")).buffer
    for agent in range(3):
        dataset = load_minari(tmp_path / "datasets", f"r2bc/navigation-agent{agent}-v0")
        meta = r2bc_metadata(dataset)
        assert meta["task"] == "navigation" and meta["agent"] == agent and meta["seed"] == 1
        assert meta["demonstrator"]["kind"] == "expert" and meta["action_low"] == [-1.0, -1.0]
        assert meta["episodes"] == [agent, agent + 3]  # round-robin: agent n taught in episodes n and n + 3
        assert dataset.total_episodes == 2
        for episode, index in zip(dataset.iterate_episodes(), meta["episodes"]):
            kept = buffer.keep[1, index, :, agent]
            obs = buffer.obs[1, index, :, agent][kept].numpy()
            label = buffer.label[1, index, :, agent][kept].numpy()
            assert np.array_equal(episode.observations[:-1], obs) and np.array_equal(episode.actions, label)
            assert np.array_equal(episode.observations[-1], obs[-1])  # the final state is not recorded: repeated
            assert episode.truncations[-1] and not episode.terminations.any()


def test_an_export_names_what_it_cannot_read_and_does_not_overwrite(run_folder, tmp_path):
    needs("minari")
    from r2bc.datasets import export_minari

    with pytest.raises(ValueError, match="has no 'dagger' buffer; it ran r2bc, jbc, offline_noop"):
        export_minari(run_folder, tmp_path / "d", method="dagger")
    with pytest.raises(ValueError, match="trained seeds 0..1, not 5"):
        export_minari(run_folder, tmp_path / "d", seed=5)
    with pytest.raises(ValueError, match="neither a session folder"):
        export_minari(tmp_path, tmp_path / "d")
    export_minari(run_folder, tmp_path / "d", progress=lambda line: None)
    with pytest.raises(FileExistsError, match="give another --out"):
        export_minari(run_folder, tmp_path / "d", progress=lambda line: None)
