"""The command line is made from the options records and keeps every flag users' scripts give it."""

import re
import shlex
from pathlib import Path

import pytest

from r2bc.cli import COMMANDS, help_of, parse

README = Path(__file__).resolve().parents[1] / "README.md"

#: Every flag and positional argument of r2bc 0.3.0's hand-written parser (read off it before the redesign).
FLAGS_0_3_0 = {
    "train": ("--agents --attention --attention-period --budget --demonstrator --demos --device --eval-every "
              "--expert --hidden --horizon --k --method --noise-seed --out --quiet --reaction-delay --scenario-arg "
              "--seeds --stick-noise --success --task", []),
    "teach": ("--agents --async-refits --attention --attention-period --budget --countdown --demonstrator --expert "
              "--hidden --horizon --host --import-deployment --intervention-seconds --interventions --k "
              "--keep-interventions --mode --noise-seed --open --port --reaction-delay --scenario-arg --seed "
              "--session --speed --stick-noise --success --task", []),
    "export": ("--onnx --out --seed-index", ["source"]),
    "deploy": ("--actuation-lag --actuation-noise --box-drag --box-topic --dropped-frames --expert --goals --host "
               "--intervention-seconds --interventions --link --log --open --port --profile --realtime --robot-ids "
               "--runs --seed --steps --studio --tracking-noise --url", ["folder"]),
    "eval": ("--expert", ["target"]),
    "sweep": ("--address --agents --device --engine --horizon --out --profile --quiet --scenario-arg --success "
              "--task", []),
    "report": ("--results", []),
    "expert train": ("--agents --device --entropy-coef --frames --frames-per-iter --heuristic-gain --horizon "
                     "--init-from --init-from-heuristic --init-std --lr --minibatch-size --n-envs --out --resume "
                     "--scenario-arg --seed --success --task --work-dir", []),
    "expert eval": ("--agents --checkpoint --horizon --scenario-arg --success --task", []),
}


#: The positional arguments' values to give with the flags each command requires.
REQUIRED = {"export": ["--out", "y"]}


@pytest.mark.parametrize("command", sorted(FLAGS_0_3_0))
def test_every_flag_of_0_3_0_is_still_there(command, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")  # one column (tyro sets wide help side by side): each flag opens its row
    flags = set(re.findall(r"^[│ ] {0,2}(?:-h, )?(--[a-z0-9-]+)", help_of(command), flags=re.M)) - {"--help"}
    expected, expected_positional = FLAGS_0_3_0[command]
    assert set(expected.split()) <= flags, set(expected.split()) - flags
    if expected_positional:
        _, options = parse([*command.split(), "x", *REQUIRED.get(command, [])])
        assert [getattr(options, name) for name in expected_positional] == ["x"]


def _readme_commands() -> list[list[str]]:
    """Every ``r2bc ...`` line in the code blocks of the README and the documentation's pages (continuations
    joined, comments dropped)."""
    text = "\n".join(p.read_text() for p in [README, *sorted((README.parent / "docs").glob("*.md"))])
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith("r2bc"):
                lines.append(shlex.split(line)[1:])
    return lines


def test_every_command_line_the_readme_and_the_docs_show_parses_into_its_options_record():
    commands = _readme_commands()
    assert len(commands) >= 20
    for argv in commands:
        command, options = parse(argv)
        assert command is None and argv == [] or isinstance(options, COMMANDS[command][0]), argv


def test_defaults_come_from_the_records():
    from r2bc.experiment.commands import TrainOptions
    from r2bc.experiment.run import RunConfig
    from r2bc.policies import HIDDEN
    from r2bc.web.pages import DEFAULT_PORT

    train = parse(["train"])[1]
    assert train == TrainOptions() and train.method == RunConfig.methods and train.hidden == HIDDEN
    teach = parse(["teach"])[1]
    assert teach.server.port == DEFAULT_PORT and teach.demonstrator.demonstrator == "person"
    deploy = parse(["deploy", "x", "--studio"])[1]
    assert deploy.budget().count == 2 and deploy.budget().seconds == 3.0


def test_bad_values_are_one_line_errors(capsys):
    from r2bc.cli import main

    for argv, message in ((["train", "--method"], "r2bc: error: --method needs at least one value"),
                          (["expert", "train", "--task", "navigation", "--init-from-heuristic", "--init-from", "x.pt"],
                           "r2bc: error: give either init_from_heuristic or init_from, not both")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.strip() == message, err
    with pytest.raises(SystemExit) as refused:  # a value of the wrong kind: tyro's own message, status 2
        main(["train", "--seeds", "three"])
    assert refused.value.code == 2 and "--seeds" in capsys.readouterr().err
