"""Settings records read back from their folders' JSON are checked by pydantic: a typo'd key is named with the
keys the record takes, a value of the wrong kind is refused, and what is written reads back as the same record."""

import json

import pytest

from r2bc.demonstrators import DemonstratorSpec, Imperfections
from r2bc.session import SessionConfig


def test_a_session_config_reads_back_as_itself_and_a_typo_is_named_with_the_valid_keys():
    config = SessionConfig(task="balance", hidden=(8, 8), teachers=1, intervention_seconds=2.5,
                           demonstrator=DemonstratorSpec("expert", Imperfections(reaction_delay=0.2)))
    written = json.loads(json.dumps(config.to_json()))
    assert "teachers" not in written and "turns" not in written  # as sessions were written before these settings
    assert SessionConfig.from_json(written) == config

    refusals = {
        "session.json: unknown setting sede (it takes task, mode, seed,": {**written, "sede": 2},
        "session.json: unknown setting fit.epocs (fit takes batch_size,": {**written, "fit": {**written["fit"],
                                                                                              "epocs": 1}},
        "unknown setting demonstrator.imperfections.delay (demonstrator.imperfections takes reaction_delay,": {
            **written, "demonstrator": {"kind": "expert", "imperfections": {"delay": 0.2}}},
        "session.json: seed: Input should be a valid integer": {**written, "seed": "two"},
        "session.json: unknown mode 'fast'": {**written, "mode": "fast"},  # the record's own check
    }
    for message, bad in refusals.items():
        with pytest.raises(ValueError) as refused:
            SessionConfig.from_json(bad)
        assert message in str(refused.value) and "\n" not in str(refused.value), str(refused.value)


def test_a_run_config_reads_back_as_itself_and_every_shipped_one_opens():
    from pathlib import Path

    from r2bc.experiment.run import RunConfig
    from r2bc.fit import FitSettings

    config = RunConfig(task="transport", methods=("r2bc", "dagger"), budget=12, seeds=2, hidden=(8, 8),
                       fit=FitSettings(max_steps=50), turns="uncertainty",
                       demonstrator=DemonstratorSpec("expert", Imperfections(reaction_delay=0.2)))
    written = json.loads(json.dumps(config.to_json()))
    assert RunConfig.from_json(written) == config and written["methods"] == ["r2bc", "dagger"]
    results = Path(__file__).resolve().parent.parent / "results"
    shipped = sorted(p for p in results.glob("*/*/config.json") if p.parts[-3] != "archive")
    assert shipped  # the sweeps' run folders, as a user's older folder would be read (r2bc-run/2)
    for path in shipped:
        kept = json.loads(path.read_text())["config"]
        assert RunConfig.from_json(kept).to_json() == {**RunConfig().to_json(), **kept}, path

    with pytest.raises(ValueError, match=r"config.json: unknown setting budgte \(it takes task, methods, budget,"):
        RunConfig.from_json({**written, "budgte": 3})
    with pytest.raises(ValueError, match=r"config.json: unknown setting fit.max_stepz \(fit takes "):
        RunConfig.from_json({**written, "fit": {**written["fit"], "max_stepz": 3}})
    with pytest.raises(ValueError, match="config.json: budget"):
        RunConfig.from_json({**written, "budget": "many"})
