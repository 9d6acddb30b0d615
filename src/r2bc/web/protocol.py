"""What the page may send, as typed messages checked before anything acts on them.

Every message is a JSON object of at most ``MAX_MESSAGE_BYTES`` with a known ``type`` and fields of the right
kind, one pydantic model per type. Numbers must be finite; stick values outside [-1, 1] are clamped (with the
reason logged); anything else is refused with a one-line reason and changes nothing. A refused message never
stops the server or touches the session. The page's hosts (r2bc.studio, r2bc.robot.page) get the models.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

MAX_MESSAGE_BYTES = 4096
VIEWS = ("teach", "watch", "replay")
REPLAYS = ("demonstration", "watch", "deployment")
_WHOLE_MAX = 2**53


class BadMessage(ValueError):
    """A message the page's host refuses: the reason is sent back to the page and logged."""


def _whole(value, what: str, low: int = 0, high: int = _WHOLE_MAX) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{what} must be a whole number in [{low}, {high}], got {value!r}")
    return value


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")
    return float(value)


def _whole_field(name: str):
    return BeforeValidator(lambda v: _whole(v, name))


def _one_of(values: tuple, reason: str):
    """A field whose value must be one of ``values`` (refused with ``reason`` otherwise)."""
    def check(v):
        if v not in values:
            raise ValueError(reason)
        return v

    return BeforeValidator(check)


class Message(BaseModel):
    model_config = ConfigDict(frozen=True, extra="ignore")


class Start(Message):
    type: Literal["start"]


class Discard(Message):
    type: Literal["discard"]


class Pause(Message):
    type: Literal["pause"]


class Ping(Message):
    """The page measures the link's round trip: the pong echoes ``sent``."""

    type: Literal["ping"]
    sent: Annotated[float, BeforeValidator(lambda v: _number(v, "sent"))] = 0.0


class TakeControl(Message):
    """This page asks to drive (``seat``: that seat, 0-based; default the first free one, else the first): the
    page that held that seat becomes a viewer."""

    type: Literal["take_control"]
    seat: Optional[int] = Field(None, ge=0)


class Visibility(Message):
    type: Literal["visibility"]
    hidden: bool = Field(None, validate_default=True)

    @field_validator("hidden", mode="before")
    @classmethod
    def _hidden(cls, v):
        if not isinstance(v, bool):
            raise ValueError("visibility needs hidden: true or false")
        return v


def _robot(value, info: ValidationInfo) -> int:
    return _whole(value, "robot", 0, info.context["n_agents"] - 1)


class Select(Message):
    type: Literal["select"]
    robot: int = Field(None, validate_default=True)

    @field_validator("robot", mode="before")
    @classmethod
    def _robot(cls, v, info: ValidationInfo):
        return _robot(v, info)


class View(Message):
    type: Literal["view"]
    view: Annotated[str, _one_of(VIEWS, f"view must be one of {', '.join(VIEWS)}")] = Field(None, validate_default=True)


class Replay(Message):
    type: Literal["replay"]
    kind: Annotated[str, _one_of(REPLAYS, f"replay needs kind: {', '.join(REPLAYS)}")] = Field(
        None, validate_default=True)
    index: Annotated[int, _whole_field("index")] = Field(None, validate_default=True)


class Mapping(Message):
    type: Literal["mapping"]
    mapping: dict = Field(None, validate_default=True)

    @field_validator("mapping", mode="before")
    @classmethod
    def _mapping(cls, mapping):
        if not isinstance(mapping, dict) or len(mapping) > 64:
            raise ValueError("mapping must be an object of at most 64 entries")
        for key, value in mapping.items():
            if not isinstance(key, str) or len(key) > 40 or not isinstance(value, (str, int, float, list)):
                raise ValueError(f"mapping entry {key!r} is not a control name and a key, button or list")
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"mapping entry {key!r} is not finite")
        return mapping


class Input(Message):
    """The sticks of the agents the person drives (in the unit box), once per frame of the page."""

    type: Literal["input"]
    seq: Annotated[int, _whole_field("seq")] = Field(None, validate_default=True)
    """The page's counter; the state messages echo the last applied one (input -> applied latency)."""
    attempt: Optional[Annotated[int, _whole_field("attempt")]] = None
    """The episode start this input answers: a late answer to an earlier episode is not applied."""
    tick: Optional[Annotated[int, _whole_field("tick")]] = None
    """The tick of the state the page showed when the input was made (None: not said; taken as the newest)."""
    sent: Annotated[float, BeforeValidator(lambda v: _number(v, "sent"))] = 0.0
    actions: list[list[float]] = Field(None, validate_default=True)
    """One [x, y] per driven agent (watch mode: the selected robot's), clamped to [-1, 1]."""
    hold: bool = False
    """RB / Shift held: take over the selected robot (watch mode, deployments)."""
    robot: Optional[int] = None
    """The selected robot."""
    rtt: Optional[Annotated[float, BeforeValidator(lambda v: _number(v, "rtt"))]] = None
    """ms: the link's round trip as the page last measured it (ping -> pong)."""

    @field_validator("actions", mode="before")
    @classmethod
    def _actions(cls, actions, info: ValidationInfo):
        n, dim = info.context["n_agents"], info.context["action_dim"]
        if not isinstance(actions, list) or len(actions) > n:
            raise ValueError(f"actions must be a list of at most {n} [x, y] pairs")
        clean = []
        for i, a in enumerate(actions):
            if not isinstance(a, list) or len(a) != dim:
                raise ValueError(f"actions[{i}] must be a list of {dim} numbers")
            values = [_number(v, f"actions[{i}][{j}]") for j, v in enumerate(a)]
            clamped = [max(-1.0, min(1.0, v)) for v in values]
            if clamped != values:
                info.context["notes"].append(f"actions[{i}] {values} clamped to [-1, 1]")
            clean.append(clamped)
        return clean

    @field_validator("hold", mode="before")
    @classmethod
    def _hold(cls, v):
        return v if isinstance(v, bool) else False  # anything but true or false: not held

    @field_validator("robot", mode="before")
    @classmethod
    def _robot(cls, v, info: ValidationInfo):
        return None if v is None else _robot(v, info)


MESSAGES: dict[str, type[Message]] = {"start": Start, "discard": Discard, "pause": Pause, "ping": Ping,
                                      "take_control": TakeControl, "visibility": Visibility, "select": Select,
                                      "view": View, "replay": Replay, "mapping": Mapping, "input": Input}
AnyMessage = Union[Start, Discard, Pause, Ping, TakeControl, Visibility, Select, View, Replay, Mapping, Input]
#: What only the page that drives may send: everything that acts on the session, the episode or the robots.
DRIVING = frozenset({"input", "start", "discard", "pause", "select", "view", "mapping", "visibility"})


def _refuse_constant(name: str):
    raise BadMessage(f"{name} is not a number JSON allows")


def validate(obj: Any, n_agents: int, action_dim: int = 2) -> tuple[AnyMessage, list[str]]:
    """A decoded message -> (its model, notes on values that were clamped), or ``BadMessage``."""
    if not isinstance(obj, dict):
        raise BadMessage("a message must be a JSON object")
    model = MESSAGES.get(obj.get("type")) if isinstance(obj.get("type"), str) else None
    if model is None:
        raise BadMessage(f"unknown message type {obj.get('type')!r}")
    notes: list[str] = []
    try:
        context = {"n_agents": n_agents, "action_dim": action_dim, "notes": notes}
        return model.model_validate(obj, context=context), notes
    except ValidationError as exc:
        error = exc.errors()[0]
        reason = error["msg"].removeprefix("Value error, ")
        if error["type"] != "value_error":  # pydantic's own wording: say which field
            reason = f"{'.'.join(map(str, error['loc']))}: {reason}"
        raise BadMessage(reason) from None


def parse(text: str | bytes, n_agents: int, action_dim: int = 2) -> tuple[AnyMessage, list[str]]:
    """A raw websocket message -> (the validated message, notes on values that were clamped)."""
    if isinstance(text, bytes):
        raise BadMessage("binary messages are not accepted")
    if len(text.encode("utf-8", "surrogatepass")) > MAX_MESSAGE_BYTES:
        raise BadMessage(f"message of {len(text)} characters is over the {MAX_MESSAGE_BYTES}-byte limit")
    try:
        obj = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise BadMessage(f"not JSON ({exc.msg} at character {exc.pos})") from None
    return validate(obj, n_agents, action_dim)
