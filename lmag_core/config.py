"""Configuration is data: dataclasses saved as version-stamped JSON, loaded with unknown keys refused."""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from pathlib import Path
from typing import ClassVar


class JSONConfig:
    """Mixin for a config dataclass: ``to_dict``/``from_dict``/``to_json``/``from_json``."""

    format_version: ClassVar[int] = 1

    def to_dict(self) -> dict:
        return {"format_version": self.format_version, **asdict(self)}

    @classmethod
    def from_dict(cls, data: dict):
        """Inverse of ``to_dict``; unknown keys or another format version raise ValueError."""
        data = dict(data)
        version = data.pop("format_version", cls.format_version)
        if version != cls.format_version:
            raise ValueError(f"{cls.__name__} format version {version} is not supported (expected {cls.format_version})")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys: {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**data)

    def to_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_json(cls, path: str | Path):
        return cls.from_dict(json.loads(Path(path).read_text()))
