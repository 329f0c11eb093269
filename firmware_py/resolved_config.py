"""A resolved controller configuration as a file: what a runner hands the firmware process.

The runner builds the configuration it runs (controller.toml, told the bench file's datasheet
values, the supply of the run, the scenario's changes) and writes it, SI, as JSON: every field of
:class:`~firmware_py.controller_config.ControllerConfig` by name, nested records as objects,
enumerations by name. The firmware reads it back to the identical value (``==``) and validates it
as any configuration; nothing is re-derived, and nothing travels as ``key=repr(value)`` text.
A broken file is a :class:`~firmware_py.controller_config.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import types
import typing
from pathlib import Path

from firmware_py.controller_config import ConfigError, ControllerConfig

FORMAT = "force-bench resolved controller configuration, version 1"


def _plain(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"a non-finite value {value!r} cannot be a configuration")
    return value


def resolved_config_json(config: ControllerConfig) -> str:
    """``config`` as the text of a resolved-configuration file (JSON, SI)."""
    return json.dumps({"format": FORMAT, "config": _plain(config)}, indent=1, allow_nan=False)


def write_resolved_config(config: ControllerConfig, path: Path | str) -> Path:
    """Write ``config`` to ``path`` (JSON, SI); returns the path."""
    path = Path(path)
    path.write_text(resolved_config_json(config))
    return path


def _build(hint, value, key: str):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _build(hint, value, key)
    if origin is tuple:
        if not isinstance(value, list) or len(value) != len(args):
            raise ConfigError(key, f"expected a list of {len(args)} values, got {value!r}")
        return tuple(_build(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected an object, got {value!r}")
        hints = typing.get_type_hints(hint)
        names = {f.name for f in dataclasses.fields(hint)}
        unknown, missing = set(value) - names, names - set(value)
        if unknown or missing:
            bad = sorted(unknown or missing)[0]
            raise ConfigError(f"{key}.{bad}" if key else bad, "unknown key" if unknown else "missing")
        return hint(**{n: _build(hints[n], value[n], f"{key}.{n}" if key else n) for n in names})
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint[value]
        except (KeyError, TypeError):
            raise ConfigError(key, f"{value!r} is not one of {', '.join(m.name for m in hint)}") from None
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(key, f"expected a finite number, got {value!r}")
        return float(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        return value
    raise ConfigError(key, f"cannot read a value of type {hint!r}")  # pragma: no cover


def read_resolved_config(path: Path | str) -> ControllerConfig:
    """The configuration :func:`write_resolved_config` wrote, validated; ConfigError naming the key."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(None, "not found", path=path) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(None, f"not a resolved configuration: {exc}", path=path) from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ConfigError("format", f"expected {FORMAT!r}", path=path)
    try:
        return _build(ControllerConfig, document.get("config"), "")
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.problem, path=path) from None
    except (TypeError, ValueError) as exc:  # the configuration's own validation
        raise ConfigError(getattr(exc, "key", None), str(exc), path=path) from None
