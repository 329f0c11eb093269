"""A TOML file checked against declared keys: type, range, unit scale, default, once.

Keys carry their unit in the name (``upper_bar``, ``stroke_mm``); a :class:`Key` says the scale to
SI, the physical range and the default. :func:`check` returns the SI values by dotted key, or
raises the caller's error type naming the key: a missing key, a wrong type, a value out of range,
an unknown (misspelt) key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

REQUIRED = object()  # a Key without a default must be in the file


@dataclass(frozen=True)
class Key:
    """One TOML key: ``name`` is its dotted path; numbers are scaled to SI by ``scale``."""

    name: str
    scale: float = 1.0
    low: float | None = None  # SI, inclusive unless low_open
    high: float | None = None  # SI, inclusive
    default: object = REQUIRED  # in file units (as it would be written in the TOML)
    choices: tuple[str, ...] | None = None  # a string key: one of these
    integer: bool = False
    low_open: bool = False
    optional: bool = False  # may be absent (value None) even without a default
    text: bool = False  # any string (a name, a description, a file name)

    def si(self, raw, fail: Callable[[str, str], Exception]):
        """The SI value of ``raw`` (file units), or ``fail(key, problem)`` raised."""
        if self.text:
            if not isinstance(raw, str):
                raise fail(self.name, f"must be a string, got {type(raw).__name__} {raw!r}")
            return raw
        if self.choices is not None:
            if not isinstance(raw, str) or raw not in self.choices:
                raise fail(self.name, f"{raw!r} is not one of {', '.join(self.choices)}")
            return raw
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise fail(self.name, f"must be a number, got {type(raw).__name__} {raw!r}")
        if self.integer and (not float(raw).is_integer()):
            raise fail(self.name, f"must be a whole number, got {raw!r}")
        value = float(raw) * self.scale
        too_low = self.low is not None and (value <= self.low if self.low_open else value < self.low)
        too_high = self.high is not None and value > self.high
        if not math.isfinite(value) or too_low or too_high:
            lo = "" if self.low is None else f"{'>' if self.low_open else '>='} {self.low / self.scale:g}"
            hi = "" if self.high is None else f"<= {self.high / self.scale:g}"
            raise fail(self.name, f"{raw!r} is out of range (must be {' and '.join(p for p in (lo, hi) if p)})")
        return int(round(value)) if self.integer else value


def read_toml(path: Path | str, fail: Callable[[str | None, str], Exception]) -> dict:
    """The parsed file; ``fail(None, problem)`` for a missing file or invalid TOML."""
    try:
        with Path(path).open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError as exc:
        raise fail(None, "file not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise fail(None, f"not valid TOML ({exc})") from exc


def flatten(table: Mapping, prefix: str = "") -> dict[str, object]:
    """{'a': {'b': 1}} -> {'a.b': 1}."""
    flat: dict[str, object] = {}
    for name, value in table.items():
        key = f"{prefix}{name}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{key}."))
        else:
            flat[key] = value
    return flat


def check(flat: Mapping[str, object], keys: tuple[Key, ...], fail: Callable[[str, str], Exception],
          *, prefix: str = "") -> dict[str, object]:
    """SI values of ``keys`` from the flattened file (only keys under ``prefix`` are this
    schema's: any other key under it is unknown). Defaults fill absent keys."""
    by_name = {key.name: key for key in keys}
    for name in flat:
        if name.startswith(prefix) and name not in by_name:
            raise fail(name, "unknown key (misspelt?)")
    values: dict[str, object] = {}
    for key in keys:
        if key.name in flat:
            values[key.name] = key.si(flat[key.name], fail)
        elif key.default is not REQUIRED:
            values[key.name] = key.si(key.default, fail)
        elif key.optional:
            values[key.name] = None
        else:
            raise fail(key.name, "missing")
    return values
