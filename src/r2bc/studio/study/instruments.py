"""The questionnaires: NASA-TLX (raw) after every condition, SUS at the end, an optional comment.

NASA-TLX (Hart & Staveland 1988), raw: six subscales, each 0-100 in steps of 5, higher is worse on every one
(Performance runs from "perfect" at 0 to "failure" at 100); RTLX is their unweighted mean. SUS (Brooke 1996):
ten statements answered 1-5 (strongly disagree to strongly agree), odd ones positive, even ones negative;
score = 2.5 x (sum(odd - 1) + sum(5 - even)), 0-100. The raw answers are what is stored; scores are computed.
"""

from __future__ import annotations

from typing import Optional

TLX = (
    ("mental", "Mental demand", "How mentally demanding was the task?", "Very low", "Very high"),
    ("physical", "Physical demand", "How physically demanding was the task?", "Very low", "Very high"),
    ("temporal", "Temporal demand", "How hurried or rushed was the pace of the task?", "Very low", "Very high"),
    ("performance", "Performance", "How successful were you in accomplishing what you were asked to do?",
     "Perfect", "Failure"),
    ("effort", "Effort", "How hard did you have to work to accomplish your level of performance?", "Very low",
     "Very high"),
    ("frustration", "Frustration", "How insecure, discouraged, irritated, stressed and annoyed were you?",
     "Very low", "Very high"),
)
SUS = (
    "I think that I would like to use this system frequently.",
    "I found the system unnecessarily complex.",
    "I thought the system was easy to use.",
    "I think that I would need the support of a technical person to be able to use this system.",
    "I found the various functions in this system were well integrated.",
    "I thought there was too much inconsistency in this system.",
    "I would imagine that most people would learn to use this system very quickly.",
    "I found the system very cumbersome to use.",
    "I felt very confident using the system.",
    "I needed to learn a lot of things before I could get going with this system.",
)
COMMENT_LIMIT = 2000


def check_tlx(answers: dict) -> dict:
    """The six subscales as integers 0-100 in steps of 5; ValueError naming the first wrong one."""
    if not isinstance(answers, dict):
        raise ValueError(f"TLX answers are an object of the {len(TLX)} subscales, got {type(answers).__name__}")
    out = {}
    for key, name, *_ in TLX:
        value = answers.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) \
                or not 0 <= value <= 100 or int(value) % 5:
            raise ValueError(f"TLX {name.lower()} must be 0-100 in steps of 5, got {value!r}")
        out[key] = int(value)
    extra = set(answers) - set(out)
    if extra:
        raise ValueError(f"TLX has no item {', '.join(sorted(extra))}")
    return out


def raw_tlx(answers: dict) -> float:
    """RTLX: the unweighted mean of the six subscales (0-100, higher is more workload)."""
    return sum(answers[key] for key, *_ in TLX) / len(TLX)


def check_sus(answers: list) -> list[int]:
    """Ten answers 1-5; ValueError naming the first wrong one."""
    if not isinstance(answers, list) or len(answers) != len(SUS):
        raise ValueError(f"SUS needs {len(SUS)} answers, got {len(answers) if isinstance(answers, list) else answers!r}")
    for i, value in enumerate(answers):
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 5:
            raise ValueError(f"SUS item {i + 1} must be 1-5, got {value!r}")
    return list(answers)


def sus_score(answers: list[int]) -> float:
    """Brooke's score, 0-100: odd items (1st, 3rd, ...) count answer - 1, even ones 5 - answer, times 2.5."""
    return 2.5 * sum((a - 1) if i % 2 == 0 else (5 - a) for i, a in enumerate(answers))


def check_comment(text: Optional[str]) -> str:
    if text is None:
        return ""
    if not isinstance(text, str):
        raise ValueError("the comment must be text")
    if len(text) > COMMENT_LIMIT:
        raise ValueError(f"the comment is longer than {COMMENT_LIMIT} characters")
    return text.strip()
