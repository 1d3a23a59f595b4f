"""Configuration is data: dataclasses saved as version-stamped JSON, loaded with unknown keys refused.

``from_dict`` checks every field once against its type annotation (bool, int, float, str, tuples of int,
``X | None``, nested config dataclasses) and names the field that is wrong; the CLI, the Python API and the
widgets all build configs through it, so they share that one check. Range checks live in each config's
``__post_init__``.

Removed options: a config class lists each field it no longer has in ``RETIRED``, with its default, the one
value that trains as today's code does. ``from_saved`` (what reads a stored config: a run's ``config.json``, a
saved agent's, a shipped policy's record) drops such a key at that value, so the configs stored with the
shipped policies keep loading; another value is refused, naming the key. ``from_dict`` refuses them all.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, ClassVar

from lmag_core.arguments import shown as _shown
from lmag_core.errors import ConfigError

AGENT_FILE = "agent.json"  # a saved agent's config (Agent.save_pretrained); it marks an agent folder


def _check(owner: str, name: str, hint: Any, value: Any) -> Any:
    """``value`` as the type ``hint`` (a JSON list becomes a tuple); ConfigError if it is not one."""
    where = f"{owner}.{name}"
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in (o for o in options if o is not type(None)):
            try:
                return _check(owner, name, option, value)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}={_shown(value)} is none of {hint}")
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        if isinstance(value, dict) and issubclass(hint, JSONConfig):
            return hint.from_dict(value)
        raise ConfigError(f"{where} must be a {hint.__name__} or a dict of its fields, got {_shown(value)}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list, got {_shown(value)}")
        item = typing.get_args(hint)[0]
        return tuple(_check(owner, f"{name}[{i}]", item, v) for i, v in enumerate(value))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a dict, got {_shown(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {_shown(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {_shown(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {_shown(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {_shown(value)}")
        return value
    return value


def check_fields(config: Any) -> None:
    """Check (and convert, as ``from_dict`` does) every field of the dataclass ``config`` against its annotation,
    so that a config built directly is refused as a JSON one is; ConfigError naming the field otherwise."""
    owner = type(config).__name__
    hints = typing.get_type_hints(type(config))
    for f in fields(config):
        object.__setattr__(config, f.name, _check(owner, f.name, hints[f.name], getattr(config, f.name)))


class JSONConfig:
    """Mixin for a config dataclass: ``to_dict``/``from_dict``/``to_json``/``from_json``, typed and nested."""

    format_version: ClassVar[int] = 1
    RETIRED: ClassVar[dict[str, Any]] = {}  # removed field -> the default it had (see the module docstring)

    def to_dict(self) -> dict:
        return {"format_version": self.format_version, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict):
        """Inverse of ``to_dict``: unknown keys, another format version or a value of the wrong type raise."""
        if not isinstance(data, dict):  # e.g. a JSON file that holds a list
            raise ConfigError(f"{cls.__name__} must be a dict of its fields, got {_shown(data)}")
        data = dict(data)
        version = data.pop("format_version", cls.format_version)
        if version != cls.format_version:
            raise ConfigError(f"{cls.__name__} format version {version} is not supported (expected {cls.format_version})")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown {cls.__name__} keys: {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        required = [f.name for f in fields(cls) if f.init and f.default is dataclasses.MISSING
                    and f.default_factory is dataclasses.MISSING]
        missing = [name for name in required if name not in data]
        if missing:
            raise ConfigError(f"{cls.__name__} lacks the keys {', '.join(missing)}; give them (keys: {', '.join(sorted(known))})")
        hints = typing.get_type_hints(cls)
        values = {k: _check(cls.__name__, k, hints[k], v) for k, v in data.items()}
        try:
            return cls(**values)
        except ConfigError:
            raise
        except ValueError as err:  # a range check in __post_init__
            raise ConfigError(f"{cls.__name__}: {err}") from None

    @classmethod
    def from_saved(cls, data: dict):
        """``from_dict`` of a stored config: RETIRED keys at their defaults are dropped first (nested configs'
        too); one at another value raises ConfigError naming it."""
        return cls.from_dict(cls._without_retired(data))

    @classmethod
    def _without_retired(cls, data: dict) -> dict:
        if not isinstance(data, dict):
            return data  # from_dict says what is wrong with it
        data = dict(data)
        for key, default in cls.RETIRED.items():
            if key not in data:
                continue
            value = data.pop(key)
            if value != default or isinstance(value, bool) != isinstance(default, bool):
                raise ConfigError(f"{cls.__name__}.{key} is not an option any more: a saved config may hold it only "
                                  f"at its default {_shown(default)}, not {_shown(value)}")
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            hint = hints[f.name]
            if isinstance(hint, type) and issubclass(hint, JSONConfig) and f.name in data:
                data[f.name] = hint._without_retired(data[f.name])
        return data

    def replace(self, **changes):
        """A copy with ``changes``, checked like ``from_dict`` (nested configs accept dicts of changes)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        for key, value in changes.items():
            current = values.get(key)
            if isinstance(current, JSONConfig) and isinstance(value, dict):
                value = current.replace(**value)
            values[key] = value
        return type(self).from_dict(values)

    def to_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_json(cls, path: str | Path):
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:  # missing, not text, not JSON
            raise ConfigError(f"{path}: not a readable {cls.__name__} JSON file ({err})") from None
        try:
            return cls.from_saved(data)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None
