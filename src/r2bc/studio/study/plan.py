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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

from r2bc.needs import SESSION_TURNS

MODES = ("round-robin", "joint")
ORDERS = ("balanced-latin-square", "as-listed")
QUESTIONNAIRES = ("tlx", "sus", "comment")


@dataclass(frozen=True)
class Condition:
    name: str
    mode: str
    """A studio mode: round-robin (R2BC) or joint (JBC's demonstrations)."""
    turns: str = "round-robin"
    """Who is taught next in a round-robin condition: round-robin or uncertainty (r2bc teach --turns)."""


@dataclass(frozen=True)
class StudyPlan:
    task: str
    conditions: tuple[Condition, ...]
    minutes_per_condition: float
    title: str = "A teaching study"
    agents: Optional[int] = None
    practice_episodes: int = 2
    order: str = "balanced-latin-square"
    questionnaires: dict = field(default_factory=lambda: {"tlx": True, "sus": True, "comment": True})
    consent: str = ("You will teach a team of simulated robots with a gamepad (or the keyboard), and where you drive "
                    "every robot at once, with two gamepads. Nothing that names you is recorded: you are a "
                    "participant id. You may stop at any time.")
    break_seconds: float = 60.0
    joint_gamepads: bool = True
    """Joint conditions start only with the gamepads their stick mapping needs (one stick per robot): a person
    at the keyboard would leave robots idle and skew the condition. False lets the keyboard's key clusters
    drive them too."""
    effect_sizes: tuple[float, ...] = (0.5, 0.8, 1.2)
    """The paired effects the study is designed to detect, as Cohen's d_z (the mean difference between two
    conditions over its standard deviation across participants); the report draws power against participants
    for each, at its own Holm-adjusted α. The first is the one the study is sized for."""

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
    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ValueError(f"{where}: {what}")

    need(isinstance(raw, dict), "must be an object of settings")
    known = set(StudyPlan.__dataclass_fields__)
    need(not set(raw) - known, f"unknown setting(s) {', '.join(sorted(set(raw) - known))}; it takes "
                               f"{', '.join(sorted(known))}")
    for key in ("task", "conditions", "minutes_per_condition"):
        need(key in raw, f"{key} is missing")
    need(isinstance(raw["task"], str) and raw["task"], "task must name an r2bc task")
    conditions = raw["conditions"]
    need(isinstance(conditions, list) and len(conditions) >= 2, "conditions must list at least two conditions")
    parsed = []
    for i, c in enumerate(conditions):
        need(isinstance(c, dict) and isinstance(c.get("name"), str) and c["name"].strip(),
             f"conditions[{i}] must have a name")
        need(c.get("mode") != "watch", f"conditions[{i}] ({c.get('name')}): watch and intervene is not a study "
             "condition yet: the studio refits on its demonstrations' schedule, so a condition taught by takeovers "
             "alone would never refit")
        need(c.get("mode") in MODES, f"conditions[{i}] ({c.get('name')}): mode must be one of {', '.join(MODES)}")
        need(set(c) <= {"name", "mode", "turns"},
             f"conditions[{i}]: unknown field(s) {', '.join(sorted(set(c) - {'name', 'mode', 'turns'}))}; a condition takes name, mode, turns")
        need(c.get("turns", "round-robin") in SESSION_TURNS and (c.get("turns", "round-robin") == "round-robin"
                                                                  or c.get("mode") == "round-robin"),
             f"conditions[{i}] ({c.get('name')}): turns must be one of {', '.join(SESSION_TURNS)} (uncertainty: in a "
             "round-robin condition)")
        need(c["name"].replace("-", "").replace("_", "").isalnum(),
             f"conditions[{i}]: name {c['name']!r} may hold letters, digits, - and _ only (it names a folder)")
        need(c["name"] != "practice", f"conditions[{i}]: practice names the practice session's folder; call it "
                                      "something else")
        parsed.append(Condition(c["name"], c["mode"], c.get("turns", "round-robin")))
    need(len({c.name for c in parsed}) == len(parsed), "condition names must differ")
    minutes = raw["minutes_per_condition"]
    need(isinstance(minutes, (int, float)) and 0 < minutes <= 120, "minutes_per_condition must be in (0, 120]")
    practice = raw.get("practice_episodes", 2)
    need(isinstance(practice, int) and 0 <= practice <= 20, "practice_episodes must be a whole number from 0 to 20")
    order = raw.get("order", "balanced-latin-square")
    need(order in ORDERS, f"order must be one of {', '.join(ORDERS)}")
    questionnaires = raw.get("questionnaires", {"tlx": True, "sus": True, "comment": True})
    need(isinstance(questionnaires, dict) and set(questionnaires) <= set(QUESTIONNAIRES)
         and all(isinstance(v, bool) for v in questionnaires.values()),
         f"questionnaires must map {', '.join(QUESTIONNAIRES)} to true or false")
    agents = raw.get("agents")
    need(agents is None or (isinstance(agents, int) and agents >= 1), "agents must be a positive whole number")
    break_seconds = raw.get("break_seconds", 60.0)
    need(isinstance(break_seconds, (int, float)) and 0 <= break_seconds <= 3600, "break_seconds must be in [0, 3600]")
    consent = raw.get("consent", StudyPlan.consent)
    need(isinstance(consent, str) and consent.strip(), "consent must be the text a participant accepts")
    title = raw.get("title", StudyPlan.title)
    need(isinstance(title, str), "title must be text")
    joint_gamepads = raw.get("joint_gamepads", True)
    need(isinstance(joint_gamepads, bool), "joint_gamepads must be true (joint conditions need gamepads) or false")
    if joint_gamepads and any(c.mode == "joint" for c in parsed) and "consent" in raw:
        need("gamepads" in consent.lower(), "consent must tell participants that a joint condition is taught with "
             "gamepads (joint_gamepads is true); or set joint_gamepads to false")
    effects = raw.get("effect_sizes", list(StudyPlan.effect_sizes))
    need(isinstance(effects, list) and 1 <= len(effects) <= 3
         and all(isinstance(e, (int, float)) and not isinstance(e, bool) and 0 < e <= 5 for e in effects),
         "effect_sizes must list one to three effects (Cohen's d_z, each in (0, 5]) the study should detect")
    return StudyPlan(task=raw["task"], conditions=tuple(parsed), minutes_per_condition=float(minutes), title=title,
                     agents=agents, practice_episodes=practice, order=order,
                     questionnaires={k: questionnaires.get(k, False) for k in QUESTIONNAIRES}, consent=consent,
                     break_seconds=float(break_seconds), joint_gamepads=joint_gamepads,
                     effect_sizes=tuple(float(e) for e in effects))
