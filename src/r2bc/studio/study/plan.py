"""A user study's plan: the task, the teaching conditions, each participant's time per condition, the order,
the questionnaires, the consent text and the breaks — one JSON or TOML file, checked as it is read.

    {
      "title": "Round-robin against joint teaching",
      "task": "navigation",                     # any r2bc task (and "agents" for another team size)
      "conditions": [                           # each a studio mode (and, round-robin, a turn rule)
        {"name": "round-robin", "mode": "round-robin"},
        {"name": "joint", "mode": "joint"}      # or {"name": "adaptive", "mode": "round-robin", "turns": "uncertainty"}
      ],
      "minutes_per_condition": 3,               # person-minutes of teaching: the session stops itself
      "practice_episodes": 2,                   # before the first condition, not kept
      "order": "balanced-latin-square",         # or "as-listed"
      "questionnaires": {"tlx": true, "sus": true, "comment": true},
      "consent": "You will teach simulated robots ...",
      "break_seconds": 60
    }

Minutes are episode time (what the person spends driving: episodes x the task's episode seconds), so a
condition lasts as long for a person at real time as for a simulated participant at any speed.
"""

from __future__ import annotations

import json
import tomllib
import dataclasses
from dataclasses import asdict, field
from pathlib import Path
from typing import Annotated, Literal, Optional

from pydantic import ConfigDict, Field, StrictBool, StrictStr, TypeAdapter, ValidationError, field_validator, model_validator
from pydantic.dataclasses import dataclass

from r2bc.needs import SESSION_TURNS

MODES = ("round-robin", "joint")
ORDERS = ("balanced-latin-square", "as-listed")
QUESTIONNAIRES = ("tlx", "sus", "comment")


CHECKED = ConfigDict(extra="forbid")
"""A plan's records refuse a setting they do not have (a typo'd key is named, with the ones they take)."""
Number = Annotated[float, Field(strict=True)]
"""A number as JSON or TOML writes one: not a string, not true or false."""


@dataclass(frozen=True, config=CHECKED)
class Condition:
    name: StrictStr
    mode: StrictStr
    """A studio mode: round-robin (R2BC) or joint (JBC's demonstrations)."""
    turns: StrictStr = "round-robin"
    """Who is taught next in a round-robin condition: round-robin or uncertainty (r2bc teach --turns)."""

    @field_validator("name")
    @classmethod
    def _name(cls, name: str) -> str:
        if not name.strip():
            raise ValueError("a condition must have a name")
        if not name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"name {name!r} may hold letters, digits, - and _ only (it names a folder)")
        if name == "practice":
            raise ValueError("practice names the practice session's folder; call it something else")
        return name

    @field_validator("mode")
    @classmethod
    def _mode(cls, mode: str) -> str:
        if mode == "watch":
            raise ValueError("watch and intervene is not a study condition yet: the studio refits on its "
                             "demonstrations' schedule, so a condition taught by takeovers alone would never refit")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
        return mode

    @model_validator(mode="after")
    def _turns(self) -> "Condition":
        if self.turns not in SESSION_TURNS or (self.turns != "round-robin" and self.mode != "round-robin"):
            raise ValueError(f"turns must be one of {', '.join(SESSION_TURNS)} (uncertainty: in a round-robin "
                             "condition)")
        return self


@dataclass(frozen=True, config=CHECKED)
class StudyPlan:
    task: Annotated[StrictStr, Field(min_length=1)]
    conditions: Annotated[tuple[Condition, ...], Field(min_length=2)]
    minutes_per_condition: Annotated[Number, Field(gt=0, le=120)]
    """Person-minutes of teaching per condition."""
    title: StrictStr = "A teaching study"
    agents: Optional[Annotated[int, Field(strict=True, ge=1)]] = None
    practice_episodes: Annotated[int, Field(strict=True, ge=0, le=20)] = 2
    order: Literal[ORDERS] = "balanced-latin-square"
    questionnaires: dict[Literal[QUESTIONNAIRES], StrictBool] = field(
        default_factory=lambda: {"tlx": True, "sus": True, "comment": True})
    consent: Annotated[StrictStr, Field(min_length=1)] = (
        "You will teach a team of simulated robots with a gamepad (or the keyboard), and where you drive every robot "
        "at once, with two gamepads. Nothing that names you is recorded: you are a participant id. You may stop at "
        "any time.")
    break_seconds: Annotated[Number, Field(ge=0, le=3600)] = 60.0
    joint_gamepads: StrictBool = True
    """Joint conditions start only with the gamepads their stick mapping needs (one stick per robot): a person
    at the keyboard would leave robots idle and skew the condition. False lets the keyboard's key clusters
    drive them too."""
    effect_sizes: Annotated[tuple[Annotated[Number, Field(gt=0, le=5)], ...], Field(min_length=1, max_length=3)] = (
        0.5, 0.8, 1.2)
    """The paired effects the study is designed to detect, as Cohen's d_z (the mean difference between two
    conditions over its standard deviation across participants); the report draws power against participants
    for each, at its own Holm-adjusted α. The first is the one the study is sized for."""

    @model_validator(mode="after")
    def _names_differ(self) -> "StudyPlan":
        if len({c.name for c in self.conditions}) != len(self.conditions):
            raise ValueError("condition names must differ")
        return self

    def to_json(self) -> dict:
        return {**asdict(self), "conditions": [asdict(c) for c in self.conditions]}

    def episodes_per_condition(self, episode_seconds: float) -> int:
        """Whole episodes that fit in a condition's minutes (at least one)."""
        return max(1, int(self.minutes_per_condition * 60 // episode_seconds))


def read_plan(path: Path) -> StudyPlan:
    """A plan file (.json or .toml); one-line errors naming the field for anything wrong."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no study plan at {path}")
    try:
        raw = tomllib.loads(path.read_text()) if path.suffix == ".toml" else json.loads(path.read_text())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{path} is not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {exc}") from None
    return plan_from(raw, str(path))


def plan_from(raw: dict, where: str = "the plan") -> StudyPlan:
    """The plan ``raw`` (a JSON or TOML document) checked as a StudyPlan; one line naming the field otherwise."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: must be an object of settings")
    try:
        plan = TypeAdapter(StudyPlan).validate_python(raw)
    except ValidationError as err:
        raise ValueError(f"{where}: {_one_line(err.errors()[0])}") from None
    if plan.joint_gamepads and any(c.mode == "joint" for c in plan.conditions) and "consent" in raw and \
            "gamepads" not in plan.consent.lower():
        raise ValueError(f"{where}: consent must tell participants that a joint condition is taught with gamepads "
                         "(joint_gamepads is true); or set joint_gamepads to false")
    return dataclasses.replace(plan, questionnaires={k: plan.questionnaires.get(k, False) for k in QUESTIONNAIRES})


def _one_line(error: dict) -> str:
    """pydantic's first error as the plan's one line: where in the plan, and what is wrong there."""
    loc = "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in error["loc"]).lstrip(".")
    if error["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
        record = Condition if any(isinstance(part, int) for part in error["loc"]) else StudyPlan
        takes = ", ".join(f.name for f in dataclasses.fields(record))
        return f"unknown setting {loc} ({'a condition' if record is Condition else 'the plan'} takes {takes})"
    if error["type"] == "missing":
        return f"{loc} is missing"
    message = error["msg"].removeprefix("Value error, ")
    return f"{loc}: {message}" if loc else message
