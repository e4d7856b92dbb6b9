"""The run's config travels with the run: the world serves it, every other node fetches it
(`swarm_protocol.node.serve_config`, `fetch_config`); this module compares them.

The world answers queries on ``swarm/<run>/world/config`` with the config it runs (the
tables of its ``config.toml``, its command-line overrides applied) and the config's hash.
Agents and the observer fetch it when they start, so hosts cannot disagree and a node needs no
config file of its own; a node given its own ``--config`` checks it against the world's and
refuses to join if any key differs, naming the keys (`differences`).

The hash (`messages.config_hash`) is the SHA-256 of the config's canonical JSON, the same on
every host for the same tables; nodes log its first 12 characters.
"""

from __future__ import annotations

import math
from typing import Any

from swarm_protocol.errors import ConfigError
from swarm_protocol.messages import ServedConfig, config_hash


def served(tables: dict[str, Any]) -> ServedConfig:
    return ServedConfig(tables, config_hash(tables))


def _flat(tables: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in tables.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{name}."))
        else:
            out[name] = value
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return (a == b and type(a) is type(b)) or (_number(a) and _number(b) and a == b)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def differences(mine: dict[str, Any], world: dict[str, Any]) -> list[str]:
    """Every key whose value differs between two configs, as ``table.key: A here, B in the
    world's``, in key order; a key only one side has counts as differing."""
    a, b = _flat(mine), _flat(world)
    out = []
    for key in sorted(set(a) | set(b)):
        if key not in a:
            out.append(f"{key}: absent here, {b[key]!r} in the world's")
        elif key not in b:
            out.append(f"{key}: {a[key]!r} here, absent from the world's")
        elif not _same(a[key], b[key]):
            out.append(f"{key}: {a[key]!r} here, {b[key]!r} in the world's")
    return out


def agree(mine: dict[str, Any] | None, world: ServedConfig, *, source: str) -> dict[str, Any]:
    """The tables a node runs: the world's; `mine` (from `source`) must equal them."""
    if mine is not None:
        diff = differences(mine, world.tables)
        if diff:
            raise ConfigError(
                f"{source} differs from the config the world runs ({world.sha256[:12]}) in "
                f"{len(diff)} key(s): {'; '.join(diff)}. Start this node without --config to "
                f"take the world's, or give it the world's file"
            )
    return world.tables


def setting(tables: dict[str, Any], table: str, key: str, given: Any, *, option: str) -> Any:
    """A node setting that must agree with the run's config (a fitness, a clock): the
    config's ``[table] key``; a command line that gives it too must say the same."""
    configured = tables.get(table, {}).get(key)
    if given is not None and configured is not None and given != configured:
        raise ConfigError(
            f"{option} {given} differs from the run's config: [{table}] {key} = {configured!r}"
        )
    value = given if given is not None else configured
    if value is None:
        raise ConfigError(f"give {option}: the run's config has no [{table}] {key}")
    return value


SMS_EVERY = 10  # the default of [swarm] record_sms_every


def sms_every(tables: dict[str, Any]) -> int:
    """``[swarm] record_sms_every``: every how many evaluations a recording shows each robot's
    trajectory coloured by the sensori-motor state of each step (0: never). The world, the
    agents and the observer read it from the same served config, so they record the same
    evaluations."""
    value = tables.get("swarm", {}).get("record_sms_every", SMS_EVERY)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"[swarm] record_sms_every must be an integer >= 0, got {value!r}")
    return value
