"""Frozen typed configs built from TOML mappings, with unknown keys rejected by name.

Each component declares a frozen dataclass next to its code (``WorldConfig`` in
``world_server``, ``EvolutionConfig`` in ``robot_agent`` ...). `build` turns one TOML table into
such a dataclass: every key must be a field (an unknown key is a `ConfigError` that names it and
lists the valid ones), values are type-checked, nested dataclasses are nested tables, and a
``__post_init__`` that raises ``ValueError`` becomes a `ConfigError` naming the table.
`to_dict` is the inverse, so a resolved config written to ``config.toml`` reruns the same run.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from swarm_protocol.errors import ConfigError

T = TypeVar("T")
#: The arena of a run that names none (``[world] arena``): every process must agree on it.
DEFAULT_ARENA = "hard"


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or unparsable file is a `ConfigError` naming it."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def build(
    cls: type[T], data: Mapping[str, Any] | None, *, where: str, table: tuple[str, ...] = ()
) -> T:
    """Build the frozen dataclass `cls` from the mapping `data` (a TOML table).

    `where` names the source (a file) and `table` the path of the table, so errors read like
    ``my.toml [evolution]: unknown key(s) 'sigmaa'; valid ones are ...``.
    """
    here = f"{where} [{'.'.join(table)}]" if table else where
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{here}: expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        kind = "key(s)" if table else "table(s)"
        raise ConfigError(
            f"{here}: unknown {kind} {', '.join(repr(k) for k in unknown)}; "
            f"valid ones are {', '.join(sorted(fields))}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        if dataclasses.is_dataclass(hints[name]):
            kwargs[name] = build(hints[name], value, where=where, table=(*table, name))
        else:
            kwargs[name] = _coerce(hints[name], value, key=f"{here} {name}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{here}: {exc}") from None


def load_sections(path: str | Path | None, schemas: Mapping[str, type]) -> dict[str, Any]:
    """The tables `schemas` names from a run's config.toml (defaults without a file).

    A node reads only its own tables; the launcher that wrote the file validated the rest.
    """
    data = {} if path is None else load_toml(path)
    return sections(data, str(path) if path is not None else "defaults", schemas)


def sections(data: Mapping[str, Any], where: str, schemas: Mapping[str, type]) -> dict[str, Any]:
    """The tables `schemas` names, built from a config's `data` (read from `where`)."""
    return {
        name: build(cls, data.get(name), where=where, table=(name,))
        for name, cls in schemas.items()
    }


def to_dict(obj: Any) -> dict[str, Any]:
    """The TOML-ready mapping of a config dataclass (tuples become lists, None is dropped)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            continue
        if dataclasses.is_dataclass(value):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def _coerce(hint: Any, value: Any, *, key: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(args[0], value, key=key)
    if origin is typing.Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise ConfigError(f"{key}: expected one of {list(choices)}, got {value!r}")
        return value
    if origin is tuple:
        (item, *_rest) = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return tuple(_coerce(item, v, key=f"{key}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported config type {hint!r}")  # a bug in a Config class


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A run's budget and protocol, shared by every process of a run.

    ``protocol = "paper"``: every evaluation starts from the arena's start pose ("All robots
    start from the same point", the paper's section 4). ``"embodied"``: no reset, the next
    controller starts where the last one stopped (true on-board evolution).
    """

    seed: int = 0
    evaluations: int = 2000
    steps: int = 2000
    protocol: typing.Literal["paper", "embodied"] = "paper"

    def __post_init__(self) -> None:
        if self.evaluations < 1 or self.steps < 1:
            raise ValueError("evaluations and steps must be >= 1")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
