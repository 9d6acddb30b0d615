"""What the page may send, checked before anything acts on it.

Every message is a JSON object of at most ``MAX_MESSAGE_BYTES`` with a known ``type`` and fields of the right
kind. Numbers must be finite; stick values outside [-1, 1] are clamped (with the reason logged); anything else
is refused with a one-line reason and changes nothing. A refused message never stops the server or touches
the session.
"""

from __future__ import annotations

import json
import math

MAX_MESSAGE_BYTES = 4096
COMMANDS = {"start", "discard", "pause", "visibility", "select", "input", "mapping", "view", "replay", "ping"}
VIEWS = ("teach", "watch", "replay")
REPLAYS = ("demonstration", "watch", "deployment")


class BadMessage(ValueError):
    """A message the studio refuses: the reason is sent back to the page and logged."""


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadMessage(f"{what} must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise BadMessage(f"{what} must be finite, got {value}")
    return float(value)


def _integer(value, what: str, low: int = 0, high: int = 2**53) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise BadMessage(f"{what} must be a whole number in [{low}, {high}], got {value!r}")
    return value


def _refuse_constant(name: str):
    raise BadMessage(f"{name} is not a number JSON allows")


def parse(text: str | bytes, n_agents: int, action_dim: int = 2) -> tuple[dict, list[str]]:
    """A raw websocket message -> (the validated message, notes on values that were clamped)."""
    if isinstance(text, bytes):
        raise BadMessage("binary messages are not accepted")
    if len(text.encode("utf-8", "surrogatepass")) > MAX_MESSAGE_BYTES:
        raise BadMessage(f"message of {len(text)} characters is over the {MAX_MESSAGE_BYTES}-byte limit")
    try:
        msg = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise BadMessage(f"not JSON ({exc.msg} at character {exc.pos})") from None
    if not isinstance(msg, dict):
        raise BadMessage("a message must be a JSON object")
    kind = msg.get("type")
    if kind not in COMMANDS:
        raise BadMessage(f"unknown message type {kind!r}")
    notes: list[str] = []
    out: dict = {"type": kind}
    if kind == "input":
        out["seq"] = _integer(msg.get("seq"), "seq")
        if "attempt" in msg:
            out["attempt"] = _integer(msg["attempt"], "attempt")
        out["tick"] = _integer(msg.get("tick", 0), "tick")
        out["sent"] = _number(msg.get("sent", 0.0), "sent")
        actions = msg.get("actions")
        if not isinstance(actions, list) or len(actions) > n_agents:
            raise BadMessage(f"actions must be a list of at most {n_agents} [x, y] pairs")
        clean = []
        for i, a in enumerate(actions):
            if not isinstance(a, list) or len(a) != action_dim:
                raise BadMessage(f"actions[{i}] must be a list of {action_dim} numbers")
            values = [_number(v, f"actions[{i}][{j}]") for j, v in enumerate(a)]
            clamped = [max(-1.0, min(1.0, v)) for v in values]
            if clamped != values:
                notes.append(f"actions[{i}] {values} clamped to [-1, 1]")
            clean.append(clamped)
        out["actions"] = clean
        out["hold"] = bool(msg.get("hold", False)) if isinstance(msg.get("hold", False), bool) else False
        if "robot" in msg and msg["robot"] is not None:
            out["robot"] = _integer(msg["robot"], "robot", 0, n_agents - 1)
    elif kind == "visibility":
        if not isinstance(msg.get("hidden"), bool):
            raise BadMessage("visibility needs hidden: true or false")
        out["hidden"] = msg["hidden"]
    elif kind == "select":
        out["robot"] = _integer(msg.get("robot"), "robot", 0, n_agents - 1)
    elif kind == "view":
        if msg.get("view") not in VIEWS:
            raise BadMessage(f"view must be one of {', '.join(VIEWS)}")
        out["view"] = msg["view"]
    elif kind == "replay":
        if msg.get("kind") not in REPLAYS:
            raise BadMessage(f"replay needs kind: {', '.join(REPLAYS)}")
        out["kind"] = msg["kind"]
        out["index"] = _integer(msg.get("index"), "index")
    elif kind == "mapping":
        mapping = msg.get("mapping")
        if not isinstance(mapping, dict) or len(mapping) > 64:
            raise BadMessage("mapping must be an object of at most 64 entries")
        for key, value in mapping.items():
            if not isinstance(key, str) or len(key) > 40 or not isinstance(value, (str, int, float, list)):
                raise BadMessage(f"mapping entry {key!r} is not a control name and a key, button or list")
            if isinstance(value, float) and not math.isfinite(value):
                raise BadMessage(f"mapping entry {key!r} is not finite")
        out["mapping"] = mapping
    return out, notes
