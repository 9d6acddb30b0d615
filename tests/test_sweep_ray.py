"""r2bc sweep --engine ray: the local engine's rows from Ray tasks, resume without redoing units, and a failing
unit reported with its name, never dropped."""

import json
import os

import pandas as pd
import pytest

import r2bc.experiment.profiles as profiles
import r2bc.experiment.sweep as sweep

try:
    import ray  # noqa: F401
except ImportError:
    if os.environ.get("CI"):
        raise
    pytest.skip("ray is not installed (pip install -e '.[ray]')", allow_module_level=True)

TINY = profiles.Profile(seeds=2, budgets={"navigation": (6, 3)}, methods=("r2bc", "jbc", "dagger"))


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(profiles.PROFILES, "tiny", TINY)  # the driver reads profiles; units get their configs


@pytest.mark.slow
def test_a_sweep_on_a_local_ray_gives_the_local_engines_rows(tiny, tmp_path):
    local = sweep.run_sweep("tiny", tmp_path / "local", tasks=["navigation"], progress=False)
    on_ray = sweep.run_sweep("tiny", tmp_path / "ray", tasks=["navigation"], progress=False, engine="ray")
    pd.testing.assert_frame_equal(local, on_ray)
    assert set(on_ray.method) == {"r2bc", "jbc", "dagger"} and len(on_ray) == 3 * 2 * 2
    timing = json.loads((tmp_path / "ray" / "timing.json").read_text())
    assert timing["sweep"]["engine"] == "ray" and timing["sweep"]["cpus"] >= 1
    assert set(timing["navigation"]["units"]) == {"r2bc", "jbc", "dagger"}

    # a rerun finds every unit done and dispatches none
    again = sweep.run_sweep("tiny", tmp_path / "ray", tasks=["navigation"], progress=False, engine="ray")
    pd.testing.assert_frame_equal(local, again)
    assert json.loads((tmp_path / "ray" / "timing.json").read_text())["navigation"]["units"] == {}

    # a unit that fails (its checkpoint is corrupt) is retried, then reported by name; the others stay done
    (tmp_path / "ray" / "navigation" / "jbc" / "results.csv").unlink()
    (tmp_path / "ray" / "navigation" / "jbc" / "state.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(sweep.SweepFailed, match="navigation jbc: ValueError: .*state.pt is corrupt"):
        sweep.run_sweep("tiny", tmp_path / "ray", tasks=["navigation"], progress=False, engine="ray")
    failures = json.loads((tmp_path / "ray" / "failures.json").read_text())
    assert [(f["task"], f["method"]) for f in failures] == [("navigation", "jbc")]
    kept = pd.read_csv(tmp_path / "ray" / "navigation" / "results.csv")
    assert set(kept.method) == {"r2bc", "dagger"}
