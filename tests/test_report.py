import numpy as np
import pandas as pd
import pytest

from r2bc.experiment.report import check_claims, write_report


def _table(r2bc_shift=0.0, seeds=5, dagger=0.9, dart=0.88, tasks=("navigation", "balance", "buzz_wire", "transport")):
    rng = np.random.default_rng(0)
    rows = []
    for task in tasks:
        dec_jbc = 0.9 if task in ("balance", "transport") else 0.8  # the paper: better there, on par elsewhere
        for method, level in [("r2bc", 0.9 + r2bc_shift), ("jbc", 0.8), ("dec_jbc", dec_jbc), ("dagger", dagger),
                              ("dart", dart), ("offline_noop", 0.5), ("offline_random", 0.6), ("central_r2bc", 0.4),
                              ("dec_dagger", dagger), ("dec_dart", dart)]:
            for seed in range(seeds):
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
    verdicts = {c.claim: c.verdict for c in check_claims(_table(seeds=10, dart=0.9))}
    assert verdicts == {c: "holds" for c in ("C1", "C2", "C2s", "C3", "C4", "C5", "C6")}, verdicts
    dart_below = next(c for c in check_claims(_table()) if c.claim == "C2")  # 0.02 below on 5 seeds: undecided
    assert dart_below.verdict == "inconclusive", dart_below.evidence
    worse = {c.claim: c.verdict for c in check_claims(_table(r2bc_shift=-0.6))}
    assert worse["C1"] == worse["C2"] == worse["C5"] == "fails", worse


def test_two_seeds_decide_nothing():
    claims = check_claims(_table(seeds=2))
    assert {c.verdict for c in claims} == {"inconclusive"}, [(c.claim, c.verdict) for c in claims]
    assert "too few seeds" in claims[0].evidence


def test_far_above_a_baseline_is_parity_or_better_but_not_similar_and_every_p_comes_with_an_effect_size():
    """The paper's caption ("outperforms or achieves parity") is non-inferiority: far above DAgger holds, and is
    reported better; its text ("similar performance") is equivalence: the same numbers fail it."""
    claims = {c.claim: c for c in check_claims(_table(seeds=10, dagger=0.5))}
    assert claims["C2"].verdict == "holds", claims["C2"].evidence
    assert {c.outcome for c in claims["C2"].comparisons if "DAgger" in c.label} == {"better"}
    assert claims["C2s"].verdict == "fails" and "R2BC better" in claims["C2s"].evidence
    for c in claims.values():
        assert all("g = " in comparison.effect or "spread" in comparison.effect for comparison in c.comparisons)


def test_parity_needs_the_margin_shown_not_just_no_significant_difference():
    """R2BC a little below JBC with wide spread: the old rule (JBC not significantly better) said "holds"."""
    rng = np.random.default_rng(1)
    table = _table()
    noisy = table.method.isin(["r2bc", "jbc"]) & (table.eval_point == 12)
    table.loc[noisy, "normalized_score"] += rng.normal(0, 0.15, noisy.sum())
    table.loc[noisy & (table.method == "jbc"), "normalized_score"] += 0.12  # JBC 0.92, R2BC 0.90 +- 0.15
    c1 = next(c for c in check_claims(table) if c.claim == "C1")
    assert c1.verdict == "inconclusive", c1.evidence


def test_a_task_that_cannot_tell_methods_apart_is_saturated_not_evidence():
    """Standing still at 0.9 of the expert on buzz wire: its comparisons leave the verdicts and the Holm family;
    a claim tested on one task says so instead of "all four"."""
    refs = {t: {"random_return": -1.0, "expert_return": 1.0, "still_return": 0.8 if t == "buzz_wire" else -0.5,
                "expert_success": 1.0} for t in ("navigation", "balance", "buzz_wire", "transport")}
    table = _table(seeds=10, dart=0.9)
    buzz = (table.task == "buzz_wire") & (table.method == "jbc") & (table.eval_point == 12)
    table.loc[buzz, "normalized_score"] += 0.5  # JBC far above R2BC there: would fail C1 if it counted
    claims = {c.claim: c for c in check_claims(table, refs)}
    assert claims["C1"].verdict == "holds", claims["C1"].evidence
    buzz_c1 = next(c for c in claims["C1"].comparisons if c.label == "buzz_wire")
    assert buzz_c1.outcome == "saturated" and "standing still scores 0.90" in claims["C1"].evidence
    assert all(c.outcome == "saturated" for claim in claims.values() for c in claim.comparisons
               if c.label.startswith("buzz_wire"))
    assert "without saturated buzz_wire" in claims["C4"].evidence
    unsaturated = {c.claim: c for c in check_claims(table)}
    assert unsaturated["C1"].verdict == "fails"  # the same numbers, nothing saturated: the gap counts
    near_one = _table(seeds=10, dagger=0.98, dart=0.98, r2bc_shift=0.08)  # R2BC and the online ones at ~0.98
    c2 = next(c for c in check_claims(near_one) if c.claim == "C2")
    assert {c.outcome for c in c2.comparisons} == {"saturated"} and c2.verdict == "saturated"
    one = {c.claim: c for c in check_claims(_table(seeds=10, tasks=("navigation",)))}
    assert "all four" not in one["C1"].text and "balance, buzz_wire, transport not in this table" in one["C1"].text


def test_report_writes_figures_and_verdicts(tmp_path):
    _table().to_csv(tmp_path / "results.csv", index=False)
    report = write_report(tmp_path).read_text()
    for claim in ("C1", "C2", "C2s", "C3", "C4", "C5", "C6"):
        assert f"| {claim}:" in report
    assert '"In each case, R2BC outperforms or achieves parity with all baseline oracle methods" (Fig. 2 caption)' \
        in report and "| non-inferiority per task against DAgger and DART" in report
    assert "Holm-Bonferroni" in report and "| r2bc | 0.9" in report and "P(R2BC > it)" in report
    for fig in ("scores.png", "loss_gap.png", "ablations.png", "task_level.png"):
        assert (tmp_path / "figures" / fig).stat().st_size > 10_000
    assert "| task | method | normalized score | success | final distance |" in report
    import re

    assert re.search(r"\| buzz_wire \| r2bc \| 0\.\d{3} ± 0\.\d{3} \| 0\.500 ± 0\.000 \| 0\.1\d{2} ± 0\.\d{3} \|", report)


@pytest.mark.slow
def test_sweep_collects_every_task_into_one_table(tmp_path, monkeypatch):
    import r2bc.experiment.profiles as profiles
    import r2bc.experiment.sweep as sweep

    tiny = profiles.Profile(seeds=1, budgets={"navigation": (3, 3), "buzz_wire": (2, 2)}, methods=("r2bc", "jbc"))
    monkeypatch.setitem(profiles.PROFILES, "tiny", tiny)
    sweep.run_sweep("tiny", tmp_path, tasks=["navigation"], progress=False)
    table = sweep.run_sweep("tiny", tmp_path, tasks=["buzz_wire"], progress=False)
    assert set(table.task) == {"navigation", "buzz_wire"} and set(table.method) == {"r2bc", "jbc"}
    episodes = pd.read_parquet(tmp_path / "final_episodes.parquet")  # every task's, for the report
    assert set(episodes.task) == {"navigation", "buzz_wire"} and set(episodes.episodes) == {"paper", "heldout"}
    timing = (tmp_path / "timing.json").read_text()
    assert "navigation" in timing and "buzz_wire" in timing
    with pytest.raises(ValueError, match="unknown profile 'huge'"):
        sweep.run_sweep("huge", tmp_path)


def test_the_long_profile_runs_balance_and_transport_at_its_horizons_and_its_verdicts_meet_the_short_ones():
    from r2bc.experiment.claims import Claim, Comparison
    from r2bc.experiment.report import agreement_lines
    from r2bc.experiment.profiles import default_tasks
    from r2bc.experiment.sweep import sweep_configs
    from r2bc.tasks import get_task

    configs = sweep_configs("full-long", default_tasks("full-long"))
    assert [get_task(t).horizon for t in configs] == [300, 500] and all(c.seeds == 10 for c in configs.values())

    def claims(task, outcomes):
        claim = Claim("C2", "")
        claim.comparisons = [Comparison(f"{task} vs {name}", f"{name} means", 0, 1, "", outcome=o)
                             for name, o in outcomes.items()]
        return [claim]

    long = claims("transport[horizon=500]", {"DAgger": "better", "Dec-DAgger": "holds", "DART": "fails"})
    short = claims("transport", {"DAgger": "holds", "Dec-DAgger": "fails", "DART": "fails"})
    rows = agreement_lines(long, short, "results/full")[2:]
    assert [r.rsplit("|", 2)[1].strip() for r in rows] == ["agrees", "**disagrees**", "agrees"]
    assert rows[1].startswith("| C2 | transport vs Dec-DAgger | Dec-DAgger means → holds | Dec-DAgger means → fails")
    assert "no paper task in common" in agreement_lines(long, claims("navigation", {"DAgger": "holds"}), "x")[0]


def _episodes(heldout_shift: dict, seeds=5):
    """Final-budget episodes of two methods on one task, as real ones are made: each episode's difficulty shared
    by every seed and method (they all play the same episodes), a level per seed, noise; the held-out set
    shifted per method."""
    from r2bc.experiment.heldout import EPISODE_COLUMNS

    rng = np.random.default_rng(1)
    difficulty = {"paper": rng.normal(0, 0.2, 50), "heldout": rng.normal(0, 0.2, 200)}
    rows = []
    for method, level in (("r2bc", 0.60), ("dec_jbc", 0.55)):
        for seed in range(seeds):
            own = level + rng.normal(0, 0.03)
            for which, hard in difficulty.items():
                scores = own + hard + heldout_shift.get(method, 0.0) * (which == "heldout") + \
                    rng.normal(0, 0.05, len(hard))
                rows += [("transport", method, seed, 288, which, e, s, s) for e, s in enumerate(scores)]
    return pd.DataFrame(rows, columns=EPISODE_COLUMNS)


def test_the_held_out_episodes_say_where_they_disagree_with_the_papers_50():
    from r2bc.experiment.heldout import report_lines

    same = "\n".join(report_lines(_episodes({})))
    assert same.count("| agree |") == 2 and "disagree beyond the interval of their difference: nowhere" in same
    assert "No pair of methods is ranked the other way round" in same
    moved = "\n".join(report_lines(_episodes({"r2bc": -0.2})))
    assert "| transport | r2bc |" in moved and moved.count("**disagree**") == 1
    assert "disagree beyond the interval of their difference: transport r2bc." in moved
    assert "transport: r2bc above dec_jbc by 0.0" in moved and "below it by 0.1" in moved
    row = next(line for line in moved.splitlines() if line.startswith("| transport | r2bc |"))
    low, high = (float(x) for x in row.split("|")[5].split("[")[1].rstrip("] ").split(","))
    assert low < -0.2 < high  # the interval of the difference holds the true shift
