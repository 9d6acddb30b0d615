"""Every results folder is made by today's code, or archived (r2bc.storage.stamps)."""

import json
from pathlib import Path

import pytest

from r2bc.experiment.profiles import stale_profile
from r2bc.storage.stamps import IN_PROGRESS, STAMP, PendingStamp, in_progress, results_folders, stale

RESULTS = Path(__file__).resolve().parent.parent / "results"


@pytest.mark.parametrize("folder", [p.name for p in results_folders(RESULTS)])
def test_a_results_folder_is_made_by_todays_code(folder):
    running = in_progress(RESULTS / folder)
    if running:
        readme = (RESULTS.parent / "README.md").read_text()
        assert f"generated from results/{folder}/" not in readme, f"the README cites {folder}, which is not finished"
        pytest.skip(f"results/{folder} is not finished: {running}")
    why = stale(RESULTS / folder) or stale_profile(RESULTS / folder)
    assert why is None, why


def test_a_stale_folder_is_named_with_what_changed_and_what_to_do(tmp_path, monkeypatch):
    import r2bc.experiment.profiles as profiles
    import r2bc.storage.stamps as stamps

    folder = tmp_path / "made-today"
    folder.mkdir()
    assert "no stamp.json" in stale(folder)
    pending = PendingStamp("r2bc sweep --profile quick --out made-today", ("r2bc.experiment.sweep",),
                           profile={"name": "quick", "entry": profiles.profile_record("quick")})
    monkeypatch.setattr(stamps, "_digest", lambda path: "edited while it ran")
    pending.write(folder)  # the sources as they were when the run began
    monkeypatch.undo()
    assert stale(folder) is None
    stamp = json.loads((folder / STAMP).read_text())
    assert "r2bc/methods.py" in stamp["sources"] and "r2bc/engine.py" in stamp["sources"]  # what computes numbers
    assert not [f for f in stamp["sources"] if f in ("r2bc/cli.py", "r2bc/experiment/profiles.py")
                or f.startswith(("r2bc/studio/", "r2bc/robot/"))]  # not text, the profile table, or other commands
    monkeypatch.setitem(profiles.PROFILES, "full-long", profiles.Profile(seeds=1, budgets={}))
    assert stale(folder) is None and stale_profile(folder) is None  # another profile changed: not this folder's
    monkeypatch.setitem(profiles.PROFILES, "quick", profiles.Profile(seeds=3, budgets={}))
    assert "profile 'quick' changed since" in stale_profile(folder)
    monkeypatch.undo()
    stamp["sources"]["r2bc/methods.py"] = "0" * 64  # as if methods.py had changed since the folder was made
    stamp["packages"]["vmas"] = "1.0.0"
    (folder / STAMP).write_text(json.dumps(stamp))
    why = stale(folder)
    assert "changed since: r2bc/methods.py" in why and "vmas 1.0.0 then" in why
    assert "rerun `r2bc sweep --profile quick --out made-today`" in why and "results/archive/" in why
    (folder / IN_PROGRESS).write_text("a run that has not ended\n")
    with pytest.raises(ValueError, match="both stamp.json and IN_PROGRESS.md"):
        in_progress(folder)  # a finished run that kept its marker is refused, not skipped


def test_a_cell_by_cell_study_resumes_and_counts_the_minutes_it_computed_not_those_it_waited(tmp_path):
    import time

    from r2bc.storage.stamps import CellFolder

    made = []

    def work(name, path):
        time.sleep(0.3)  # waiting (a paused run, a busy core) is not a core's minutes
        made.append(name)
        path.write_text("seed,score\n0,1.0\n")

    folder = CellFolder(tmp_path / "study", ("r2bc.randomness",))
    assert in_progress(tmp_path / "study")
    folder.run(["a"], work)
    again = CellFolder(tmp_path / "study", ("r2bc.randomness",))  # killed after cell a, started again
    minutes = again.run(["a", "b"], work)
    assert made == ["a", "b"] and minutes < 0.3 / 60
    again.finish("# done\n")
    assert not in_progress(tmp_path / "study") and stale(tmp_path / "study") is None
    assert (tmp_path / "study" / "summary.md").read_text() == "# done\n"
