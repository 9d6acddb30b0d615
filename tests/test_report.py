import numpy as np
import pandas as pd
import pytest

from r2bc.experiment.report import check_claims, write_report


def _table(r2bc_shift=0.0):
    rng = np.random.default_rng(0)
    rows = []
    for task in ("navigation", "balance", "buzz_wire", "transport"):
        for method, level in [("r2bc", 0.9 + r2bc_shift), ("jbc", 0.8), ("dec_jbc", 0.85), ("dagger", 0.9),
                              ("dart", 0.88), ("offline_noop", 0.5), ("offline_random", 0.6), ("central_r2bc", 0.4)]:
            for seed in range(5):
                for demos in (6, 12):
                    score = level * demos / 12 + rng.normal(0, 0.02)
                    rows.append({"task": task, "method": method, "seed": seed, "demos": demos, "eval_point": demos,
                                 "labelled_steps": 100,
                                 "return": score, "normalized_score": score, "success": 0.5,
                                 "final_distance": 1.0 - score, "train_loss": 0.01,
                                 "test_loss": 0.05 if method == "jbc" else 0.02,
                                 "loss_gap": 0.04 if method == "jbc" else 0.01})
    return pd.DataFrame(rows)


def test_claims_follow_the_numbers():
    verdicts = {c["claim"]: c["holds"] for c in check_claims(_table())}
    assert verdicts == {"C1": True, "C2": True, "C3": True, "C4": True, "C5": True, "C6": True}
    worse = {c["claim"]: c["holds"] for c in check_claims(_table(r2bc_shift=-0.6))}
    assert worse["C1"] is False and worse["C2"] is False and worse["C5"] is False


def test_report_writes_figures_and_verdicts(tmp_path):
    _table().to_csv(tmp_path / "results.csv", index=False)
    report = write_report(tmp_path).read_text()
    for claim in ("C1", "C2", "C3", "C4", "C5", "C6"):
        assert f"| {claim}:" in report
    for fig in ("scores.png", "loss_gap.png", "ablations.png", "task_level.png"):
        assert (tmp_path / "figures" / fig).stat().st_size > 10_000
    assert "| task | method | normalized score | success | final distance |" in report
    import re

    assert re.search(r"\| buzz_wire \| r2bc \| 0\.\d{3} ± 0\.\d{3} \| 0\.500 ± 0\.000 \| 0\.1\d{2} ± 0\.\d{3} \|", report)


@pytest.mark.slow
def test_sweep_collects_every_task_into_one_table(tmp_path, monkeypatch):
    import r2bc.experiment.sweep as sweep

    tiny = sweep.Profile(seeds=1, budgets={"navigation": (3, 3), "buzz_wire": (2, 2)}, methods=("r2bc", "jbc"))
    monkeypatch.setitem(sweep.PROFILES, "tiny", tiny)
    sweep.run_sweep("tiny", tmp_path, tasks=["navigation"], progress=False)
    table = sweep.run_sweep("tiny", tmp_path, tasks=["buzz_wire"], progress=False)
    assert set(table.task) == {"navigation", "buzz_wire"} and set(table.method) == {"r2bc", "jbc"}
    timing = (tmp_path / "timing.json").read_text()
    assert "navigation" in timing and "buzz_wire" in timing
    with pytest.raises(ValueError, match="unknown profile 'huge'"):
        sweep.run_sweep("huge", tmp_path)
