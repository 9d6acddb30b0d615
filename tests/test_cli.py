"""The command line is made from the options records and keeps every flag users' scripts give it."""

import argparse
import re
import shlex
from pathlib import Path

import pytest

from r2bc.cli import COMMANDS, build_parser, to_options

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


def _parsers() -> dict[str, argparse.ArgumentParser]:
    found = {}

    def walk(parser, prefix):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    found[" ".join(prefix + [name])] = sub
                    walk(sub, prefix + [name])

    walk(build_parser(), [])
    return found


@pytest.mark.parametrize("command", sorted(FLAGS_0_3_0))
def test_every_flag_of_0_3_0_is_still_there(command):
    parser = _parsers()[command]
    flags = {o for a in parser._actions for o in a.option_strings if o.startswith("--")} - {"--help"}
    positional = [a.dest for a in parser._actions if not a.option_strings]
    expected, expected_positional = FLAGS_0_3_0[command]
    assert set(expected.split()) <= flags
    assert positional == expected_positional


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
    parser = build_parser()
    for argv in commands:
        args = parser.parse_args(argv)
        if args.command is None:
            continue
        cls, _ = COMMANDS[args.command_name]
        options = to_options(cls, vars(args))
        assert isinstance(options, cls)


def test_defaults_come_from_the_records():
    from r2bc.experiment.commands import TrainOptions
    from r2bc.experiment.run import RunConfig
    from r2bc.policies import HIDDEN
    from r2bc.web.pages import DEFAULT_PORT

    train = to_options(TrainOptions, vars(build_parser().parse_args(["train"])))
    assert train == TrainOptions() and train.method == RunConfig.methods and train.hidden == HIDDEN
    teach = to_options(COMMANDS["teach"][0], vars(build_parser().parse_args(["teach"])))
    assert teach.server.port == DEFAULT_PORT and teach.demonstrator.demonstrator == "person"
    deploy = to_options(COMMANDS["deploy"][0], vars(build_parser().parse_args(["deploy", "x", "--studio"])))
    assert deploy.budget().count == 2 and deploy.budget().seconds == 3.0
