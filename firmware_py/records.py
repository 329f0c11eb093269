"""Building frozen dataclass records on the per-sample path without the cost of their ``__init__``.

A frozen dataclass's generated ``__init__`` stores every field with ``object.__setattr__`` (the
frozen class refuses plain assignment): ~0.5 µs per field on the bench PC, ~10 µs for a
ControlOutput, several times per sample. :func:`record_maker` returns, for a frozen dataclass
with ``__slots__`` (and no ``__post_init__``), a plain function that takes the fields
positionally, in their declared order, and stores each through its slot descriptor: the very
object the class would build (same type, same field values; equal, hashable, immutable), built
2-3x faster. The class itself is untouched; ``Cls(...)`` still works everywhere else.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable


def record_maker(cls: type) -> Callable:
    """``make(*fields) -> cls`` for a frozen, slotted dataclass without ``__post_init__``."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a frozen dataclass with slots")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__: its constructor must run")
    names = [f.name for f in dataclasses.fields(cls)]
    namespace = {"_new": object.__new__, "_cls": cls,
                 **{f"_set_{name}": getattr(cls, name).__set__ for name in names}}
    body = "".join(f"    _set_{name}(self, {name})\n" for name in names)
    source = f"def make_{cls.__name__}({', '.join(names)}):\n    self = _new(_cls)\n{body}    return self\n"
    exec(compile(source, f"<record_maker {cls.__name__}>", "exec"), namespace)  # noqa: S102 (own source)
    return namespace[f"make_{cls.__name__}"]
