"""How a config is validated and its problems worded: the field types, the strict base model, `validate`.

Every config model derives from `Strict` (unknown keys, NaN, Inf and booleans-as-numbers refused); model
validators raise `Invalid` naming their dotted keys; `validate` turns pydantic's errors into one `ConfigError`
line of `key=value: what was expected` items; `config_hash` is a config's identity in artifacts.
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import Annotated, get_args

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from alsl_cli.pipeline.errors import ConfigError

__all__ = ["Strict", "Invalid", "validate", "config_hash", "Pos", "NonNeg", "Vec2", "Range", "ScaleRange", "Name",
           "NAME_BYTES", "MAX_MAGNITUDE", "has_bool"]

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]


def _ordered(value: list[float]) -> list[float]:
    if value[0] > value[1]:
        raise ValueError(f"a range [low, high] needs low <= high, got {value}")
    return value


def _positive(value: list[float]) -> list[float]:
    if value[0] <= 0:
        raise ValueError(f"a scale range needs positive factors, got {value}")
    return value


Range = Annotated[Vec2, AfterValidator(_ordered)]            # [low, high] of a uniform draw
ScaleRange = Annotated[Range, AfterValidator(_positive)]     # ... of a factor, both ends > 0

# A run, bank, task or obstacle name becomes one folder under store.root or one HDF5 group of an artifact: one
# path component of at most this many bytes.
NAME_BYTES = 200


def _name(value: str) -> str:
    """A name that is one path component: no separator, not `.` or `..`, not empty, at most NAME_BYTES bytes.

    The one rule of every name alsl writes to disk: run, bank and task folders, obstacle groups of an artifact.
    """
    if not value or value.strip() != value:
        raise ValueError("a name must be non-empty text without leading or trailing blanks")
    if any(ord(c) < 32 or ord(c) == 127 for c in value):
        raise ValueError("a name is one line of printable text (no newline, tab or other control character)")
    if any(0xD800 <= ord(c) <= 0xDFFF for c in value):   # undecodable bytes of an argument arrive as these
        raise ValueError("a name is valid Unicode text (it holds a lone surrogate, e.g. from bytes that are not "
                         "UTF-8)")
    if "/" in value or "\\" in value or value.startswith("."):
        raise ValueError("a name is one folder or group name: no '/' or '\\', and no leading '.' ('.', '..' and "
                         "hidden names are refused)")
    if len(value.encode("utf-8")) > NAME_BYTES:
        raise ValueError(f"a name is at most {NAME_BYTES} bytes, got {len(value.encode('utf-8'))}")
    return value


Name = Annotated[str, AfterValidator(_name)]


class Strict(BaseModel):
    """The base of every config model: frozen, unknown keys refused, numbers finite and not booleans."""

    # every float key must be a finite number: NaN and Inf are refused where they are given
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _plain_values(cls, data):
        """Refuse true/false where a number is expected (pydantic would read them as 1/0), and padded text.

        Text with leading or trailing blanks (`' eigen'`) is refused, not stripped into a value not given.
        """
        if isinstance(data, dict):
            bad = [({k: v}, "expected a number, got a boolean") for k, v in data.items()
                   if k in cls.model_fields and _numeric(cls.model_fields[k].annotation) and has_bool(v)]
            bad += [({k: v}, "text with leading or trailing blanks; alsl does not strip them: give the value "
                             "without them") for k, v in data.items() if _padded(v)]
            if bad:
                raise Invalid(bad)
        return data


def _numeric(annotation) -> bool:
    """Whether a field's type holds numbers (float, int, or lists of them), not booleans or text."""
    if annotation in (float, int):
        return True
    return any(_numeric(a) for a in get_args(annotation))


def _padded(value) -> bool:
    """Whether a value is text with leading or trailing blanks, or a (nested) list holding such text."""
    if isinstance(value, str):
        return value != value.strip()
    return isinstance(value, list) and any(_padded(v) for v in value)


def has_bool(value) -> bool:
    """Whether a value is a boolean or a (nested) list holding one: where a number is expected, a mistake."""
    return isinstance(value, bool) or (isinstance(value, list) and any(has_bool(v) for v in value))


class Invalid(ValueError):
    """Cross-field problems found by a model validator.

    Each names its dotted keys (relative to the model that raises it), the values given and what was expected;
    `validate` prints them as `key=value: expected`.
    """

    def __init__(self, items: list[tuple[dict, str]]):
        self.items = items
        super().__init__("; ".join(_shown(keys) + ": " + what for keys, what in items))


def _shown(keys: dict, prefix: str = "") -> str:
    return ", ".join(f"{prefix}{k}={v!r}" for k, v in keys.items())




# Keys that do not change what a stage computes: where it is stored, how it shows progress, whether it resumes.
_NOT_HASHED = ("store", "progress", "offline.resume", "offline.overwrite", "run.overwrite", "bank.overwrite",
               "allow_failed_jobs", "max_steps", "run.fail_on_collision")


def config_hash(cfg: BaseModel) -> str:
    """SHA-256 (16 hex digits) of a validated config without the keys that do not change the numbers."""
    data = cfg.model_dump(mode="json")
    for key in _NOT_HASHED:
        *parents, last = key.split(".")
        node = data
        for p in parents:
            node = node.get(p, {})
        node.pop(last, None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def _loc(loc: tuple, data=None, absent_key: bool = False) -> str:
    """The dotted key of a pydantic error location, e.g. `scenario.obstacles[0].shape.radius`.

    pydantic puts union branch tags (`disk`, `box`, `static`, ...) and validator names into the location: a part
    is kept when it is a key of the config (`data`) at that point, or, with `absent_key` (a missing or unknown
    key), the last part.
    """
    parts, node = [], data
    for i, p in enumerate(loc):
        if isinstance(p, int):
            parts.append(f"[{p}]")
            node = node[p] if isinstance(node, list) and -len(node) <= p < len(node) else None
            continue
        p = str(p)
        if isinstance(node, dict) and p in node:
            node = node[p]
        elif (not absent_key or i < len(loc) - 1 or "[" in p or p.startswith("function-")
              or not isinstance(node, dict | None)):
            continue   # a tag, not a key
        else:
            node = None
        parts.append(("." if parts else "") + p)
    return "".join(parts)


_MISSING = object()


def _given(data, dotted: str, default):
    """The value at a dotted key (`a.b[0].c`) as the config gave it, or `default` (a model default) if absent."""
    node = data
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", dotted):
        if part.startswith("["):
            i = int(part[1:-1])
            node = node[i] if isinstance(node, list) and i < len(node) else _MISSING
        else:
            node = node.get(part, _MISSING) if isinstance(node, dict) else _MISSING
        if node is _MISSING:
            return default
    return node


def _items(e: dict, data) -> list[str]:
    """One pydantic error as `key=value: what was expected` items."""
    key = _loc(e["loc"], data, absent_key=e["type"] in ("missing", "extra_forbidden"))
    cause = (e.get("ctx") or {}).get("error")
    if isinstance(cause, Invalid):   # cross-field problems name their own keys, relative to the model
        prefix = key + "." if key else ""
        return [_shown({prefix + k: _given(data, prefix + k, v) for k, v in keys.items()}) + ": " + what
                for keys, what in cause.items]
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        return [f"{key}: unknown key"]
    if e["type"] == "missing":
        return [f"{key}: missing"]
    if e["type"] == "value_error" and isinstance(e.get("input"), dict):   # a model's own check: its message
        return [msg if not key or msg.startswith(key) else f"{key}: {msg}"]   # names the keys
    return [f"{key or '<root>'}={e.get('input')!r}: {msg}"]


# Numbers past this magnitude overflow the squares and monomials of the critic (|x|^6 of 1e154 is inf): refused.
MAX_MAGNITUDE = 1e15


def _huge(data, key: str = "") -> list[str]:
    """`key=value` of every number in a config container whose magnitude is over MAX_MAGNITUDE."""
    if isinstance(data, dict):
        return [item for k, v in data.items() for item in _huge(v, f"{key}.{k}" if key else str(k))]
    if isinstance(data, list):
        return [item for i, v in enumerate(data) for item in _huge(v, f"{key}[{i}]")]
    if isinstance(data, int | float) and not isinstance(data, bool) and abs(data) > MAX_MAGNITUDE:
        return [f"{key}={data!r}: a magnitude over {MAX_MAGNITUDE:g} (alsl's squares and monomials of it overflow)"]
    return []


def validate(data: dict, model: type[BaseModel]) -> BaseModel:
    """The model built from a resolved config container.

    Raises one ConfigError listing every bad key as `key=value: what was expected`.
    """
    huge = _huge(data)
    if huge:
        raise ConfigError("invalid config: " + "; ".join(huge))
    try:
        return model.model_validate(data)
    except ValidationError as err:
        items = [item for e in err.errors() for item in _items(e, data)]
        raise ConfigError("invalid config: " + "; ".join(dict.fromkeys(items))) from err
