"""--device: VMAS simulates and the fits train on a GPU; the policies, buffers and results stay on the CPU.

On a machine without CUDA only the CPU side runs: the default is the CPU, a run folder names the device it runs
on, and asking for a GPU that is not there is refused. With CUDA (the device tests), a GPU
run is deterministic and scores like the CPU run (its initial states are other draws of the same distributions).
"""

import pytest
import torch

from r2bc.experiment.run import RunConfig, run_experiment

SMALL = dict(task="navigation", methods=["r2bc", "jbc"], budget=6, seeds=2, eval_every=3)


def test_the_cpu_is_the_default_and_the_folder_names_its_device():
    config = RunConfig(**SMALL)
    assert config.device == "cpu" and config.to_json()["device"] == "cpu"
    assert RunConfig.from_json(config.to_json()) == config


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_a_gpu_that_is_not_there_is_refused():
    with pytest.raises(ValueError, match="sees no CUDA GPU"):
        RunConfig(**SMALL, device="cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_gpu_run_is_deterministic_and_scores_like_the_cpu_run(tmp_path):
    config = RunConfig(**{**SMALL, "budget": 24, "eval_every": 12}, device="cuda")
    assert config.to_json()["device"] == "cuda"
    first = run_experiment(config, tmp_path / "gpu1", progress=False)
    second = run_experiment(config, tmp_path / "gpu2", progress=False)
    assert first.equals(second)
    cpu = run_experiment(RunConfig(**{**SMALL, "budget": 24, "eval_every": 12}), tmp_path / "cpu", progress=False)
    gpu_score = first.groupby("method").normalized_score.mean()
    cpu_score = cpu.groupby("method").normalized_score.mean()
    assert (gpu_score - cpu_score).abs().max() < 0.35, (gpu_score, cpu_score)
